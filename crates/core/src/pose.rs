//! Rigid and similarity transforms, named `tgt_from_src`.

use crate::{CoreError, Vec3};
use nalgebra::{Matrix3, Matrix4, Quaternion, Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// A rigid transform `tgt_from_src`: `p_in_tgt = rotation * p_in_src + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vec3,
}

impl Default for Rigid3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vec3::zeros(),
        }
    }

    pub fn new(rotation: UnitQuaternion<f64>, translation: Vec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// From COLMAP's `QW QX QY QZ TX TY TZ` (Hamilton, scalar first). The quaternion is
    /// normalised; a zero or non-finite one is an error.
    pub fn from_colmap(q: [f64; 4], t: [f64; 3]) -> Result<Self, CoreError> {
        if q.iter().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(CoreError::NonFinite("pose"));
        }
        let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
        let n = quat.norm();
        if n < 1e-12 {
            return Err(CoreError::ZeroQuaternion);
        }
        Ok(Self {
            rotation: UnitQuaternion::new_unchecked(quat / n),
            translation: Vec3::new(t[0], t[1], t[2]),
        })
    }

    /// COLMAP's `[QW, QX, QY, QZ]`.
    pub fn colmap_quaternion(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// From a 4×4 homogeneous matrix that must be rigid (orthonormal rotation with det +1,
    /// last row `0 0 0 1`), to within `tol`.
    pub fn from_matrix4(m: &Matrix4<f64>, tol: f64) -> Result<Self, CoreError> {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(CoreError::NonFinite("matrix"));
        }
        let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
        if last[0].abs() > tol
            || last[1].abs() > tol
            || last[2].abs() > tol
            || (last[3] - 1.0).abs() > tol
        {
            return Err(CoreError::NotRigid(format!(
                "last row is {last:?}, expected [0, 0, 0, 1]"
            )));
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        if err > tol {
            return Err(CoreError::NotRigid(format!(
                "rotation block is not orthonormal (|RᵀR − I| = {err:.3e})"
            )));
        }
        let det = r.determinant();
        if det < 0.0 {
            return Err(CoreError::NotRigid(format!(
                "rotation block is a reflection (det = {det:.6})"
            )));
        }
        let rot = Rotation3::from_matrix_eps(&r, f64::EPSILON, 100, Rotation3::identity());
        Ok(Self {
            rotation: UnitQuaternion::from_rotation_matrix(&rot),
            translation: Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        })
    }

    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.to_rotation_matrix().matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        *self.rotation.to_rotation_matrix().matrix()
    }

    #[inline]
    pub fn transform_point(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// `src_from_tgt`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self {
            rotation: r_inv,
            translation: -(r_inv * self.translation),
        }
    }

    /// `self * other`: if `self` is `a_from_b` and `other` is `b_from_c`, the result is `a_from_c`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    /// For `cam_from_world`: the camera centre in world coordinates.
    pub fn inverse_translation(&self) -> Vec3 {
        -(self.rotation.inverse() * self.translation)
    }
}

impl std::ops::Mul for Rigid3 {
    type Output = Rigid3;
    fn mul(self, rhs: Rigid3) -> Rigid3 {
        self.compose(&rhs)
    }
}

/// A similarity transform `tgt_from_src`: `p_in_tgt = scale * rotation * p_in_src + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vec3,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: UnitQuaternion::identity(),
            translation: Vec3::zeros(),
        }
    }

    pub fn new(scale: f64, rotation: UnitQuaternion<f64>, translation: Vec3) -> Self {
        Self {
            scale,
            rotation,
            translation,
        }
    }

    #[inline]
    pub fn transform_point(&self, p: &Vec3) -> Vec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        let s_inv = 1.0 / self.scale;
        Self {
            scale: s_inv,
            rotation: r_inv,
            translation: -(s_inv * (r_inv * self.translation)),
        }
    }

    /// `self * other` (`a_from_b * b_from_c = a_from_c`).
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            scale: self.scale * other.scale,
            rotation: self.rotation * other.rotation,
            translation: self.scale * (self.rotation * other.translation) + self.translation,
        }
    }

    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation.to_rotation_matrix().matrix() * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Transform a camera pose: given `cam_from_src`, return `cam_from_tgt` for the scaled
    /// frame (`self` being `tgt_from_src`). The camera keeps its own metric scale removed:
    /// the result is rigid, with the translation scaled.
    pub fn transform_cam_from_world(&self, cam_from_src: &Rigid3) -> Rigid3 {
        // p_src = inv(self)(p_tgt); p_cam' = s * (R_c p_src + t_c) (scale the camera frame too)
        let src_from_tgt = self.inverse();
        let r = cam_from_src.rotation * src_from_tgt.rotation;
        let t = self.scale
            * (cam_from_src.rotation * src_from_tgt.translation + cam_from_src.translation);
        Rigid3::new(r, t)
    }
}

impl From<Rigid3> for Sim3 {
    fn from(r: Rigid3) -> Self {
        Self::new(1.0, r.rotation, r.translation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_rigid(rng: &mut ChaCha8Rng) -> Rigid3 {
        let axis = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let rot = UnitQuaternion::from_scaled_axis(axis * 2.0);
        Rigid3::new(
            rot,
            Vec3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
            ),
        )
    }

    #[test]
    fn rigid_inverse_compose_and_matrix() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let a = random_rigid(&mut rng);
            let b = random_rigid(&mut rng);
            let p = Vec3::new(0.1, 2.0, -3.0);
            assert!((a.inverse().transform_point(&a.transform_point(&p)) - p).norm() < 1e-12);
            assert!(
                ((a * b).transform_point(&p) - a.transform_point(&b.transform_point(&p))).norm()
                    < 1e-12
            );
            let m = Rigid3::from_matrix4(&a.to_matrix4(), 1e-9).expect("rigid");
            assert!((m.transform_point(&p) - a.transform_point(&p)).norm() < 1e-10);
            let c =
                Rigid3::from_colmap(a.colmap_quaternion(), a.translation.into()).expect("valid");
            assert!((c.transform_point(&p) - a.transform_point(&p)).norm() < 1e-12);
        }
    }

    #[test]
    fn rigid_rejects_bad_matrices_and_quaternions() {
        let mut m = Matrix4::<f64>::identity();
        m[(0, 0)] = 1.1;
        assert!(matches!(
            Rigid3::from_matrix4(&m, 1e-6),
            Err(CoreError::NotRigid(_))
        ));
        let mut m = Matrix4::<f64>::identity();
        m[(2, 2)] = -1.0;
        assert!(matches!(
            Rigid3::from_matrix4(&m, 1e-6),
            Err(CoreError::NotRigid(_))
        ));
        let mut m = Matrix4::<f64>::identity();
        m[(3, 0)] = 0.5;
        assert!(matches!(
            Rigid3::from_matrix4(&m, 1e-6),
            Err(CoreError::NotRigid(_))
        ));
        assert_eq!(
            Rigid3::from_colmap([0.0; 4], [0.0; 3]),
            Err(CoreError::ZeroQuaternion)
        );
        assert_eq!(
            Rigid3::from_colmap([1.0, f64::NAN, 0.0, 0.0], [0.0; 3]),
            Err(CoreError::NonFinite("pose"))
        );
    }

    #[test]
    fn sim3_inverse_compose_and_camera_transform() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..50 {
            let r = random_rigid(&mut rng);
            let s = Sim3::new(rng.random_range(0.1..10.0), r.rotation, r.translation);
            let p = Vec3::new(1.0, -2.0, 0.5);
            assert!((s.inverse().transform_point(&s.transform_point(&p)) - p).norm() < 1e-9);
            let s2 = s.compose(&s);
            assert!(
                (s2.transform_point(&p) - s.transform_point(&s.transform_point(&p))).norm() < 1e-8
            );
            // a camera looking at p in the src frame sees s·(its view) in the tgt frame
            let cam_from_src = random_rigid(&mut rng);
            let cam_from_tgt = s.transform_cam_from_world(&cam_from_src);
            let a = cam_from_src.transform_point(&p) * s.scale;
            let b = cam_from_tgt.transform_point(&s.transform_point(&p));
            assert!((a - b).norm() < 1e-8);
        }
    }
}
