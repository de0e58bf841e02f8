//! Where a run's views come from: the calibration and, on demand, each view's pixels.
//!
//! The pipeline works on `&dyn ViewSource` and loads a view's image only while a stage needs
//! it (a bounded cache of them), so that its memory does not grow with the number of views.
//! `retrofit-io` implements it on an ETH3D scene folder; tests implement it in memory.

use crate::{Image, Map2, SparseModel};

/// An error of a [`ViewSource`]: its message names the file where there is one.
pub type ViewSourceError = Box<dyn std::error::Error + Send + Sync>;

/// The views of a scene: their calibration, and their images loaded on demand.
pub trait ViewSource: Sync {
    /// The calibration: cameras, registered images and sparse points.
    fn model(&self) -> &SparseModel;

    /// The registered images in the order a run works them (ETH3D scenes: by name).
    fn views(&self) -> Vec<&Image> {
        self.model().images_by_name()
    }

    /// `image`'s pixels as 8-bit RGB at the size its file has (the caller checks it against the
    /// calibration). Loading a view twice gives the same pixels.
    fn load_rgb(&self, image: &Image) -> Result<Map2<[u8; 3]>, ViewSourceError>;
}
