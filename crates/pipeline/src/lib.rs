//! The reconstruction pipeline of 2K Retrofit, wiring the stage crates together:
//!
//! 1. load the scene's images (full resolution) and calibration;
//! 2. run the backbone at low resolution (plane sweep by default, an ONNX model with the `onnx`
//!    feature, or the GT oracle), giving per-view depth, confidence and the normalised entropy
//!    H(p); a backbone is a `dyn Backbone` built by [`make_backbone`], aligned to the
//!    calibration by Sim(3) when it is not metric;
//! 3. upsample nearest to full resolution (optionally, the depth of the pixels that stay
//!    unrefined bilinearly in inverse depth within smooth regions), score and select the
//!    uncertain pixels;
//! 4. refine only the selected pixels at full resolution, then fuse coarse and refined with the
//!    gate w = σ(MLP([Ŷ; ΔY; H(Ŷ); H(ΔY)]));
//! 5. fuse every view into one cloud with a multi-view consistency check.
//!
//! `Mode::Coarse` stops after step 2; `Mode::Dense` replaces steps 2–4 by the same plane sweep at
//! full resolution, the baseline the paper compares against, and polishes every pixel of it as
//! step 4 polishes the unrefined pixels (the same slanted windows and acceptance, so that the
//! baseline gets the default's support planes; `polish: None` keeps the sweep's depth).
//!
//! The views come through a `retrofit_core::ViewSource` (`retrofit-io`'s ETH3D scene, or one in
//! memory), which loads a view's image when a stage needs it: a bounded number of views'
//! images are held at once (`ReconstructOptions::images_in_memory`). File access goes through
//! `retrofit-io` only.

mod backbones;
mod budget;
mod images;
mod lru;
mod options;
mod predictions;
mod progress;
mod run;
pub mod stats;
pub mod training;
mod upsample;

pub use backbones::make_backbone;
pub use budget::{MemoryPlan, plan_memory};
pub use options::{
    BackboneKind, DEFAULT_FUSE_REPROJ_PX, DEFAULT_STRIP_PIXELS, Mode, ReconstructOptions,
};
pub use progress::{NoProgress, Progress};
pub use run::{
    CoarseCache, DEFAULT_MAPS_IN_MEMORY, MapSource, Prepared, Reconstruction, RefineCache,
    StageTimes, StoreError, StoredMaps, ViewMaps, ViewReport, ViewSink, finish, finish_to_sink,
    fuse_stored, fuse_stored_to, prepare, prepare_for, reconstruct,
};
pub use upsample::{upsample_depth_smooth, upsample_depth_smooth_rows};

use thiserror::Error;

/// Errors of the pipeline. Per-view problems are warnings (the view is skipped); these are the
/// ones that stop a run. A stage's error is kept as the `source()` (not flattened into text), so
/// that callers can classify it and print the whole chain.
#[derive(Debug, Error)]
pub enum PipelineError {
    #[error(transparent)]
    Io(#[from] retrofit_io::IoError),
    #[error("invalid options: {0}")]
    InvalidOptions(String),
    /// A stage's options were rejected by its `validate()`.
    #[error("invalid {stage} options")]
    StageOptions {
        stage: &'static str,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("no usable view: {0}")]
    NoUsableView(String),
    #[error("no sparse points bound the depth of any view: give a depth range (near, far)")]
    NoDepthRange,
    /// The backbone failed for the whole run (its own error type as the source).
    #[error("backbone")]
    Backbone(#[source] retrofit_core::BackboneError),
    #[error("selector")]
    Select(#[source] retrofit_select::SelectError),
    #[error("the sparse refinement of view {view}")]
    Refine {
        view: String,
        #[source]
        source: retrofit_refine::RefineError,
    },
    #[error("fusion")]
    Fuse(#[from] retrofit_fuse::FuseError),
    /// Storing or reading back a view's maps (the caller's depth folder).
    #[error("the depth maps of view {view}")]
    Store {
        view: String,
        #[source]
        source: crate::run::StoreError,
    },
    /// One view cannot be worked within the memory budget (estimated before any work).
    #[error(
        "view {view} ({width}x{height}) needs about {:.2} GiB, more than the memory budget of {:.2} GiB",
        *need_bytes as f64 / (1u64 << 30) as f64,
        *budget_bytes as f64 / (1u64 << 30) as f64
    )]
    OverBudget {
        view: String,
        width: u32,
        height: u32,
        need_bytes: u64,
        budget_bytes: u64,
    },
    /// A view's image, read at the start of the run, could not be read again.
    #[error("reading the image of view {view} again: {why}")]
    Reload { view: String, why: String },
    #[error("alignment to the calibrated frame")]
    Align(#[source] retrofit_align::AlignError),
    /// A defect: an invariant of the pipeline does not hold.
    #[error("internal error: {0}")]
    Internal(&'static str),
}
