//! Options of the generator.

use crate::SynthError;
use std::fmt;
use std::str::FromStr;

/// Which procedural scene to build. All share a textured ground plane and lie within a few
/// metres of the look-at centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Preset {
    /// Ground plane, two walls, two boxes, a sphere, plus poles (10–20 mm), cables (5–8 mm)
    /// sagging between them and a railing (10–20 mm): the case the paper is about.
    #[default]
    ThinStructures,
    /// Ground plane, two walls and four boxes of different sizes and orientations.
    Boxes,
    /// Ground plane, a back wall and three free-standing slanted planes.
    Planes,
}

impl Preset {
    /// Every preset, in a stable order.
    pub fn all() -> &'static [Preset] {
        &[Preset::ThinStructures, Preset::Boxes, Preset::Planes]
    }

    /// The CLI name (`retrofit synth --preset NAME`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::ThinStructures => "thin",
            Preset::Boxes => "boxes",
            Preset::Planes => "planes",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let l = s.trim().to_ascii_lowercase();
        match l.as_str() {
            "thin" | "thin-structures" | "thin_structures" | "thinstructures" => {
                Ok(Preset::ThinStructures)
            }
            _ => Preset::all()
                .iter()
                .copied()
                .find(|p| p.name() == l)
                .ok_or_else(|| SynthError::UnknownPreset {
                    name: s.to_string(),
                    known: Preset::all()
                        .iter()
                        .map(|p| p.name())
                        .collect::<Vec<_>>()
                        .join(", "),
                }),
        }
    }
}

/// The file format of the written images (GT depth files keep the same names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ImageFormat {
    /// Lossless `.png` (default): exact pixels for tests.
    #[default]
    Png,
    /// `.jpg`, as ETH3D ships its images.
    Jpeg,
}

impl ImageFormat {
    /// File extension without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpg",
        }
    }
}

impl fmt::Display for ImageFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpeg",
        })
    }
}

impl FromStr for ImageFormat {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "png" => Ok(ImageFormat::Png),
            "jpg" | "jpeg" => Ok(ImageFormat::Jpeg),
            _ => Err(SynthError::UnknownImageFormat(s.to_string())),
        }
    }
}

/// Options of [`crate::generate`]. Distances are metres, angles degrees.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// Scene content.
    pub preset: Preset,
    /// Image width in pixels (8–16384).
    pub width: u32,
    /// Image height in pixels (8–16384).
    pub height: u32,
    /// Number of views (2–128). Up to `⌊300° / view_step_deg⌋ + 1` views (21 at 15°) lie on
    /// one arc around the scene centre; more are spread over several rings (arcs at rising
    /// elevations and distances, as real captures add passes at other heights), at most
    /// [`MAX_RINGS`] of them. See [`SynthOptions::rings`].
    pub num_views: usize,
    /// Seed of every random choice (object jitter, camera jitter, textures, scan noise,
    /// keypoints). The output is bit-identical for a given seed, whatever the thread count.
    pub seed: u64,
    /// Number of laser scanner positions (1 or 2).
    pub num_scanners: usize,
    /// Angular step of the scan grid, in azimuth and inclination (0.01–10°).
    pub scan_step_deg: f64,
    /// Angular extent of the scan grid, `[azimuth, inclination]` (each in (0, 180]°), centred
    /// on the scene centre. ETH3D's reference used 50° × 40°.
    pub scan_fov_deg: [f64; 2],
    /// Standard deviation of Gaussian range noise added to the scans (0–0.01 m; 0 = exact).
    pub scan_noise_m: f64,
    /// Image file format used by [`crate::write_eth3d`] (and in the image names).
    pub image_format: ImageFormat,
    /// Mean distance from the cameras to the look-at centre (2–6 m).
    pub view_distance_m: f64,
    /// Mean azimuth step between neighbouring views (1–45°; ETH3D-like is 10–25°).
    pub view_step_deg: f64,
    /// Focal length as a fraction of the width: `fx = focal_factor · width` (0.3–3).
    pub focal_factor: f64,
    /// Stratified samples per axis for anti-aliasing pixels on edges and thin structures (1–8;
    /// the count is its square). Smooth pixels use one band-limited sample; GT depth always
    /// comes from the single ray through the pixel centre.
    pub samples_per_axis: u32,
    /// Number of keypoints cast per view to make points3D (0–100000). Points seen by at least
    /// two views are kept.
    pub points_per_view: usize,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            preset: Preset::ThinStructures,
            width: 2048,
            height: 1365,
            num_views: 8,
            seed: 0,
            num_scanners: 2,
            scan_step_deg: 0.12,
            scan_fov_deg: [60.0, 45.0],
            scan_noise_m: 0.0,
            image_format: ImageFormat::Png,
            view_distance_m: 4.0,
            view_step_deg: 15.0,
            focal_factor: 0.85,
            samples_per_axis: 3,
            points_per_view: 600,
        }
    }
}

/// The most rings of views (the highest at 70° elevation).
pub const MAX_RINGS: usize = 7;

impl SynthOptions {
    /// The most views on one ring: those that fit a 300° arc at `view_step_deg`.
    pub fn views_per_ring(&self) -> usize {
        if !(self.view_step_deg.is_finite() && self.view_step_deg > 0.0) {
            return 1;
        }
        // the single-arc rule of old, `step · (n − 1) <= 300`, with a little slack for rounding
        ((300.0 / self.view_step_deg + 1e-9).floor() as usize + 1).max(1)
    }

    /// The number of rings the views are spread over (1: one arc).
    pub fn rings(&self) -> usize {
        // exactly the old single-arc condition, so that every scene it allowed is unchanged
        if self.view_step_deg * (self.num_views as f64 - 1.0) <= 300.0 {
            return 1;
        }
        self.num_views.div_ceil(self.views_per_ring()).max(1)
    }

    /// Small, fast settings for tests: `width × height`, few views, a coarse scan.
    pub fn small(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            num_views: 4,
            scan_step_deg: 0.5,
            samples_per_axis: 2,
            points_per_view: 300,
            ..Self::default()
        }
    }

    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::InvalidOptions(m));
        let finite_in = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        if !(8..=16384).contains(&self.width) || !(8..=16384).contains(&self.height) {
            return bad(format!(
                "image size {}x{} is outside 8..=16384",
                self.width, self.height
            ));
        }
        if !(2..=128).contains(&self.num_views) {
            return bad(format!("num_views = {} is outside 2..=128", self.num_views));
        }
        if !(1..=2).contains(&self.num_scanners) {
            return bad(format!(
                "num_scanners = {} must be 1 or 2",
                self.num_scanners
            ));
        }
        if !finite_in(self.scan_step_deg, 0.01, 10.0) {
            return bad(format!(
                "scan_step_deg = {} is outside [0.01, 10]",
                self.scan_step_deg
            ));
        }
        for v in self.scan_fov_deg {
            if !(v.is_finite() && v > 0.0 && v <= 180.0) {
                return bad(format!(
                    "scan_fov_deg {:?} must be in (0, 180]",
                    self.scan_fov_deg
                ));
            }
        }
        let rays = (self.scan_fov_deg[0] / self.scan_step_deg).ceil()
            * (self.scan_fov_deg[1] / self.scan_step_deg).ceil();
        if rays > 5.0e7 {
            return bad(format!(
                "the scan grid would have {rays:.0} rays per scanner (max 5e7)"
            ));
        }
        if !finite_in(self.scan_noise_m, 0.0, 0.01) {
            return bad(format!(
                "scan_noise_m = {} is outside [0, 0.01]",
                self.scan_noise_m
            ));
        }
        if !finite_in(self.view_distance_m, 2.0, 6.0) {
            return bad(format!(
                "view_distance_m = {} is outside [2, 6]",
                self.view_distance_m
            ));
        }
        if !finite_in(self.view_step_deg, 1.0, 45.0) {
            return bad(format!(
                "view_step_deg = {} is outside [1, 45]",
                self.view_step_deg
            ));
        }
        if self.rings() > MAX_RINGS {
            return bad(format!(
                "{} views at {}° need {} rings of at most {} views (300° each); at most {MAX_RINGS} rings",
                self.num_views,
                self.view_step_deg,
                self.rings(),
                self.views_per_ring()
            ));
        }
        if !finite_in(self.focal_factor, 0.3, 3.0) {
            return bad(format!(
                "focal_factor = {} is outside [0.3, 3]",
                self.focal_factor
            ));
        }
        if !(1..=8).contains(&self.samples_per_axis) {
            return bad(format!(
                "samples_per_axis = {} is outside 1..=8",
                self.samples_per_axis
            ));
        }
        if self.points_per_view > 100_000 {
            return bad(format!(
                "points_per_view = {} is above 100000",
                self.points_per_view
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_validation() {
        for p in Preset::all() {
            assert_eq!(p.to_string().parse::<Preset>(), Ok(*p));
        }
        assert_eq!("Thin".parse::<Preset>(), Ok(Preset::ThinStructures));
        assert!(matches!(
            "nope".parse::<Preset>(),
            Err(SynthError::UnknownPreset { .. })
        ));
        assert_eq!("JPEG".parse::<ImageFormat>(), Ok(ImageFormat::Jpeg));
        assert!(SynthOptions::default().validate().is_ok());
        assert!(SynthOptions::small(64, 48).validate().is_ok());
        let o = SynthOptions {
            num_scanners: 3,
            ..SynthOptions::default()
        };
        assert!(o.validate().is_err());
        let o = SynthOptions {
            scan_noise_m: f64::NAN,
            ..SynthOptions::default()
        };
        assert!(o.validate().is_err());
        let o = SynthOptions {
            width: 4,
            ..SynthOptions::default()
        };
        assert!(o.validate().is_err());
        // more than one arc of views: rings
        let o = SynthOptions {
            num_views: 40,
            view_step_deg: 20.0,
            ..SynthOptions::default()
        };
        assert_eq!((o.views_per_ring(), o.rings()), (16, 3));
        assert!(o.validate().is_ok());
        let o = SynthOptions {
            num_views: 21,
            ..SynthOptions::default()
        };
        assert_eq!(
            o.rings(),
            1,
            "21 views at 15° span exactly 300°: one arc, as before"
        );
        let o = SynthOptions {
            num_views: 110,
            ..SynthOptions::default()
        };
        assert_eq!(o.rings(), 6);
        assert!(o.validate().is_ok());
        let o = SynthOptions {
            num_views: 128,
            view_step_deg: 45.0,
            ..SynthOptions::default()
        };
        let e = o.validate().expect_err("19 rings");
        assert!(e.to_string().contains("at most 7 rings"), "{e}");
        let o = SynthOptions {
            num_views: 129,
            ..SynthOptions::default()
        };
        assert!(o.validate().is_err());
    }
}
