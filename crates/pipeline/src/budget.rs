//! The memory a run needs at the least, checked against a budget before any work
//! (`retrofit_core::memory`'s model of the bounded pipeline).

use crate::{DEFAULT_MAPS_IN_MEMORY, Mode, PipelineError, ReconstructOptions};
use retrofit_core::SparseModel;
use retrofit_core::memory::{Bounded, ViewMemory, peak_bytes_bounded};

/// What [`plan_memory`] found.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct MemoryPlan {
    /// The view that needs the most, and its estimated peak in bytes: the process's base and
    /// the fusion's used-mask bits, and the largest of loading, the view's per-view stage (its
    /// and its source views' grey images, its final maps and one band of rows) and fusion
    /// (`retrofit_core::memory::peak_bytes_bounded`).
    pub largest_view: String,
    pub peak_bytes: u64,
    /// The budget, in bytes.
    pub budget_bytes: u64,
    /// How many views' images to hold ([`ReconstructOptions::images_in_memory`]): the views one
    /// view's per-view stage reads, and one more where the budget has room for it.
    pub images_in_memory: usize,
}

/// The model's view of an image of `w × h` pixels under `opts`.
fn view_memory(w: u32, h: u32, opts: &ReconstructOptions) -> ViewMemory {
    let (ow, oh) = match opts.output_longer_side {
        Some(side) if side < w.max(h) => {
            let s = f64::from(side) / f64::from(w.max(h));
            let r = |v: u32| ((f64::from(v) * s).round() as u32).max(1);
            (r(w), r(h))
        }
        _ => (w, h),
    };
    let mut v = ViewMemory::with_defaults(
        ow,
        oh,
        opts.backbone_longer_side,
        opts.plane_sweep.num_depths,
        opts.num_sources,
    );
    (v.image_width, v.image_height) = (w, h);
    v.band_rows = opts.strip_rows_for(ow as usize).min(u32::MAX as usize) as u32;
    v
}

/// The estimated peak of the largest view of `model` under `opts` against `budget_bytes` (the
/// used-mask bits of every view counted): an error before any work where one view cannot fit,
/// else how many views' images to hold. Only
/// sparse and coarse mode are bounded; dense mode's predictions are full-resolution maps of
/// every view, so its estimate is not flat (it is not checked).
pub fn plan_memory(
    model: &SparseModel,
    opts: &ReconstructOptions,
    budget_bytes: u64,
) -> Result<MemoryPlan, PipelineError> {
    let largest = model
        .images_by_name()
        .into_iter()
        .filter_map(|im| model.camera_of(im).map(|c| (im, c)))
        .max_by_key(|(_, c)| u64::from(c.width) * u64::from(c.height));
    let Some((image, camera)) = largest else {
        return Err(PipelineError::NoUsableView(
            "no image has a camera in the calibration".into(),
        ));
    };
    let views: Vec<ViewMemory> = model
        .images_by_name()
        .into_iter()
        .filter_map(|im| model.camera_of(im))
        .map(|c| view_memory(c.width, c.height, opts))
        .collect();
    let working = opts.num_sources + 1;
    let bounded = |held_images: usize| Bounded {
        held_images,
        load_threads: rayon::current_num_threads(),
        fuse_cache_views: DEFAULT_MAPS_IN_MEMORY,
    };
    let peak = peak_bytes_bounded(&views, &bounded(working));
    let spare = peak_bytes_bounded(&views, &bounded(working + 1));
    let plan = MemoryPlan {
        largest_view: image.name.clone(),
        peak_bytes: peak,
        budget_bytes,
        images_in_memory: if spare <= budget_bytes {
            working + 1
        } else {
            working
        },
    };
    if opts.mode != Mode::Dense && peak > budget_bytes {
        return Err(PipelineError::OverBudget {
            view: plan.largest_view,
            width: camera.width,
            height: camera.height,
            need_bytes: peak,
            budget_bytes,
        });
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_core::{Camera, Image, Rigid3};

    fn model(sizes: &[(u32, u32)]) -> SparseModel {
        let mut m = SparseModel::default();
        for (k, &(w, h)) in sizes.iter().enumerate() {
            let id = k as u32 + 1;
            let f = f64::from(w);
            m.cameras.insert(
                id,
                Camera::pinhole(id, w, h, f, f, f64::from(w) / 2.0, f64::from(h) / 2.0),
            );
            m.images.insert(
                id,
                Image {
                    id,
                    camera_id: id,
                    name: format!("v{k}.jpg"),
                    cam_from_world: Rigid3::identity(),
                    points2d: Vec::new(),
                },
            );
        }
        m
    }

    #[test]
    fn the_largest_view_sets_the_estimate_by_the_model() {
        let m = model(&[(1024, 683), (6048, 4032), (2048, 1365)]);
        let opts = ReconstructOptions::default();
        let plan = plan_memory(&m, &opts, u64::MAX).expect("fits");
        assert_eq!(plan.largest_view, "v1.jpg");
        let views = [
            ViewMemory::with_defaults(1024, 683, 512, 128, 4),
            ViewMemory::with_defaults(6048, 4032, 512, 128, 4),
            ViewMemory::with_defaults(2048, 1365, 512, 128, 4),
        ];
        let bounded = Bounded {
            held_images: 5,
            load_threads: rayon::current_num_threads(),
            fuse_cache_views: DEFAULT_MAPS_IN_MEMORY,
        };
        assert_eq!(plan.peak_bytes, peak_bytes_bounded(&views, &bounded));
        // an ETH3D view at 24 MP needs under 3 GB in the bounded pipeline, not 8
        assert!(
            (1.5e9..3.0e9).contains(&(plan.peak_bytes as f64)),
            "{}",
            plan.peak_bytes
        );
        assert_eq!(plan.images_in_memory, opts.num_sources + 2);
    }

    #[test]
    fn a_view_over_the_budget_is_refused_with_the_estimate() {
        let m = model(&[(6048, 4032)]);
        let opts = ReconstructOptions::default();
        let need = plan_memory(&m, &opts, u64::MAX).expect("fits").peak_bytes;
        match plan_memory(&m, &opts, need - 1) {
            Err(PipelineError::OverBudget {
                view,
                width,
                height,
                need_bytes,
                budget_bytes,
            }) => {
                assert_eq!((view.as_str(), width, height), ("v0.jpg", 6048, 4032));
                assert_eq!((need_bytes, budget_bytes), (need, need - 1));
            }
            other => panic!("expected OverBudget, got {other:?}"),
        }
        // just enough: fusion's maps set the peak, so a spare grey image costs nothing more
        let plan = plan_memory(&m, &opts, need).expect("fits");
        assert_eq!(plan.images_in_memory, opts.num_sources + 2);
        // a lower output resolution fits a smaller budget
        let small = ReconstructOptions {
            output_longer_side: Some(3024),
            ..ReconstructOptions::default()
        };
        assert!(plan_memory(&m, &small, need / 2).is_ok());
    }

    #[test]
    fn the_band_height_enters_the_estimate() {
        let m = model(&[(6048, 4032)]);
        let whole = ReconstructOptions {
            strip_rows: Some(4032),
            ..ReconstructOptions::default()
        };
        let default = plan_memory(&m, &ReconstructOptions::default(), u64::MAX)
            .expect("fits")
            .peak_bytes;
        let need = plan_memory(&m, &whole, u64::MAX).expect("fits").peak_bytes;
        // the whole view as one band: its lists (180 B a pixel, 4.4 GB) set the peak
        let p = 6048u64 * 4032;
        assert!(need > 180 * p && need > default, "{need} vs {default}");
        assert!(plan_memory(&m, &whole, default).is_err());
        // just enough for the stage: the working set only, no spare grey image
        let plan = plan_memory(&m, &whole, need).expect("fits");
        assert_eq!(plan.images_in_memory, whole.num_sources + 1);
        assert_eq!(
            plan_memory(&m, &whole, need + 4 * p)
                .expect("fits")
                .images_in_memory,
            whole.num_sources + 2
        );
    }
}
