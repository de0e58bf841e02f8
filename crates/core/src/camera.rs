//! Pinhole cameras in COLMAP's convention.

use crate::{CoreError, Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// The camera models retrofit accepts. Both are undistorted pinholes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CameraModel {
    /// `f cx cy`
    SimplePinhole,
    /// `fx fy cx cy`
    Pinhole,
}

impl CameraModel {
    /// COLMAP's model name.
    pub fn name(self) -> &'static str {
        match self {
            Self::SimplePinhole => "SIMPLE_PINHOLE",
            Self::Pinhole => "PINHOLE",
        }
    }

    /// COLMAP's numeric model id (used by `cameras.bin`).
    pub fn colmap_id(self) -> i32 {
        match self {
            Self::SimplePinhole => 0,
            Self::Pinhole => 1,
        }
    }

    /// Parse COLMAP's model name.
    pub fn from_name(name: &str) -> Result<Self, CoreError> {
        match name {
            "SIMPLE_PINHOLE" => Ok(Self::SimplePinhole),
            "PINHOLE" => Ok(Self::Pinhole),
            other => Err(CoreError::UnsupportedCameraModel(other.to_string())),
        }
    }

    /// Parse COLMAP's numeric model id; the name of an unsupported one is given in the error.
    pub fn from_colmap_id(id: i32) -> Result<Self, CoreError> {
        const NAMES: [&str; 11] = [
            "SIMPLE_PINHOLE",
            "PINHOLE",
            "SIMPLE_RADIAL",
            "RADIAL",
            "OPENCV",
            "OPENCV_FISHEYE",
            "FULL_OPENCV",
            "FOV",
            "SIMPLE_RADIAL_FISHEYE",
            "RADIAL_FISHEYE",
            "THIN_PRISM_FISHEYE",
        ];
        match id {
            0 => Ok(Self::SimplePinhole),
            1 => Ok(Self::Pinhole),
            _ => Err(CoreError::UnsupportedCameraModel(
                usize::try_from(id)
                    .ok()
                    .and_then(|i| NAMES.get(i))
                    .map_or_else(|| format!("model id {id}"), |s| (*s).to_string()),
            )),
        }
    }

    /// Number of parameters in COLMAP's parameter list.
    pub fn num_params(self) -> usize {
        match self {
            Self::SimplePinhole => 3,
            Self::Pinhole => 4,
        }
    }
}

/// An undistorted pinhole camera. Pixel centres sit at (0.5, 0.5) from the top-left corner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub id: u32,
    pub model: CameraModel,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Camera {
    /// A PINHOLE camera.
    pub fn pinhole(id: u32, width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            id,
            model: CameraModel::Pinhole,
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        }
    }

    /// Build from COLMAP's parameter list, validating the count and values.
    pub fn from_params(
        id: u32,
        model: CameraModel,
        width: u32,
        height: u32,
        params: &[f64],
    ) -> Result<Self, CoreError> {
        if params.len() != model.num_params() {
            return Err(CoreError::WrongParameterCount {
                model: model.name(),
                expected: model.num_params(),
                got: params.len(),
            });
        }
        let (fx, fy, cx, cy) = match model {
            CameraModel::SimplePinhole => (params[0], params[0], params[1], params[2]),
            CameraModel::Pinhole => (params[0], params[1], params[2], params[3]),
        };
        let cam = Self {
            model,
            ..Self::pinhole(id, width, height, fx, fy, cx, cy)
        };
        cam.validate()?;
        Ok(cam)
    }

    /// COLMAP's parameter list for this camera's model.
    pub fn params(&self) -> Vec<f64> {
        match self.model {
            CameraModel::SimplePinhole => vec![self.fx, self.cx, self.cy],
            CameraModel::Pinhole => vec![self.fx, self.fy, self.cx, self.cy],
        }
    }

    /// Checks that the size is non-zero and the focal lengths are finite and positive.
    pub fn validate(&self) -> Result<(), CoreError> {
        if self.width == 0 || self.height == 0 {
            return Err(CoreError::InvalidCamera(format!(
                "size {}x{} is empty",
                self.width, self.height
            )));
        }
        for (name, v) in [
            ("fx", self.fx),
            ("fy", self.fy),
            ("cx", self.cx),
            ("cy", self.cy),
        ] {
            if !v.is_finite() {
                return Err(CoreError::InvalidCamera(format!(
                    "{name} = {v} is not finite"
                )));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CoreError::InvalidCamera(format!(
                "focal length must be positive (fx = {}, fy = {})",
                self.fx, self.fy
            )));
        }
        Ok(())
    }

    /// Project a point in camera coordinates to pixel coordinates (COLMAP convention:
    /// continuous coordinates where the top-left pixel's centre is (0.5, 0.5)).
    /// Returns `None` for points at or behind the camera.
    #[inline]
    pub fn project(&self, p_in_cam: &Vec3) -> Option<Vec2> {
        if p_in_cam.z <= 0.0 {
            return None;
        }
        Some(Vec2::new(
            self.fx * p_in_cam.x / p_in_cam.z + self.cx,
            self.fy * p_in_cam.y / p_in_cam.z + self.cy,
        ))
    }

    /// The point in camera coordinates at pixel `xy` (continuous coordinates) and depth `z`
    /// along the optical axis.
    #[inline]
    pub fn unproject(&self, xy: &Vec2, z: f64) -> Vec3 {
        Vec3::new(
            (xy.x - self.cx) / self.fx * z,
            (xy.y - self.cy) / self.fy * z,
            z,
        )
    }

    /// The continuous coordinate of the centre of pixel `(col, row)`.
    #[inline]
    pub fn pixel_center(col: usize, row: usize) -> Vec2 {
        Vec2::new(col as f64 + 0.5, row as f64 + 0.5)
    }

    /// Whether a continuous coordinate lies inside the image.
    #[inline]
    pub fn contains(&self, xy: &Vec2) -> bool {
        xy.x >= 0.0 && xy.y >= 0.0 && xy.x < f64::from(self.width) && xy.y < f64::from(self.height)
    }

    /// The intrinsic matrix K.
    pub fn k(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The same camera imaged at another resolution. With the (0.5, 0.5) convention the image
    /// plane scales exactly: `x' = x · (w'/w)`, so `cx' = cx · w'/w` (no half-pixel shift).
    pub fn rescaled(&self, width: u32, height: u32) -> Self {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        let mut c = self.clone();
        c.width = width;
        c.height = height;
        c.fx *= sx;
        c.fy *= sy;
        c.cx *= sx;
        c.cy *= sy;
        if c.model == CameraModel::SimplePinhole && (sx - sy).abs() > 1e-12 {
            c.model = CameraModel::Pinhole;
        }
        c
    }

    /// The size that keeps the aspect ratio with `longer` pixels on the longer side.
    pub fn size_with_longer_side(&self, longer: u32) -> (u32, u32) {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let s = f64::from(longer) / w.max(h);
        (
            ((w * s).round() as u32).max(1),
            ((h * s).round() as u32).max(1),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_round_trip_and_pixel_centre() {
        let cam = Camera::pinhole(1, 640, 480, 500.0, 510.0, 320.0, 240.0);
        let p = Vec3::new(0.3, -0.2, 2.5);
        let uv = cam.project(&p).expect("in front");
        let q = cam.unproject(&uv, 2.5);
        assert!((p - q).norm() < 1e-12);
        // the principal point is at continuous (cx, cy) = pixel (319.5, 239.5)'s corner
        let c = cam.project(&Vec3::new(0.0, 0.0, 1.0)).expect("in front");
        assert_eq!((c.x, c.y), (320.0, 240.0));
        assert_eq!(Camera::pixel_center(0, 0), Vec2::new(0.5, 0.5));
    }

    #[test]
    fn rescale_keeps_rays() {
        let cam = Camera::pinhole(1, 3072, 2048, 2759.48, 2764.16, 1520.69, 1006.81);
        let small = cam.rescaled(512, 341);
        let p = Vec3::new(0.7, 0.1, 9.0);
        let a = cam.project(&p).expect("in front");
        let b = small.project(&p).expect("in front");
        assert!((a.x * 512.0 / 3072.0 - b.x).abs() < 1e-9);
        assert!((a.y * 341.0 / 2048.0 - b.y).abs() < 1e-9);
    }

    #[test]
    fn validation() {
        assert!(matches!(
            Camera::from_params(1, CameraModel::Pinhole, 10, 10, &[1.0, 2.0, 3.0]),
            Err(CoreError::WrongParameterCount {
                expected: 4,
                got: 3,
                ..
            })
        ));
        assert!(
            Camera::from_params(1, CameraModel::Pinhole, 10, 10, &[0.0, 1.0, 5.0, 5.0]).is_err()
        );
        assert!(
            Camera::from_params(1, CameraModel::SimplePinhole, 10, 10, &[f64::NAN, 5.0, 5.0])
                .is_err()
        );
        assert_eq!(
            CameraModel::from_name("OPENCV"),
            Err(CoreError::UnsupportedCameraModel("OPENCV".into()))
        );
        assert_eq!(
            CameraModel::from_colmap_id(10),
            Err(CoreError::UnsupportedCameraModel(
                "THIN_PRISM_FISHEYE".into()
            ))
        );
    }
}
