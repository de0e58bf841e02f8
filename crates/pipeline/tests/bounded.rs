//! The bounded per-view stage (issue 14): a run that holds one view's image at a time, or that
//! puts its backbone predictions into a store and reads them back, gives the bits of a run that
//! holds everything. The views come through `ViewSource`, here in memory, counting the loads.

use retrofit_core::{Image, Map2, SparseModel, ViewSource, ViewSourceError};
use retrofit_io::coarse_cache::CachedPrediction;
use retrofit_pipeline::{
    CoarseCache, NoProgress, ReconstructOptions, StoreError, ViewSink, finish_to_sink, prepare,
    prepare_for, reconstruct,
};
use retrofit_synth::{SynthOptions, SynthScene, generate};
use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A synthetic scene's views in memory; `load_rgb` counts the loads.
struct MemoryViews {
    scene: SynthScene,
    loads: AtomicUsize,
}

impl ViewSource for MemoryViews {
    fn model(&self) -> &SparseModel {
        &self.scene.model
    }
    fn load_rgb(&self, image: &Image) -> Result<Map2<[u8; 3]>, ViewSourceError> {
        self.loads.fetch_add(1, Ordering::Relaxed);
        let k = self
            .scene
            .image_names()
            .iter()
            .position(|n| *n == image.name)
            .ok_or("not a view of the scene")?;
        Ok(self.scene.images[k].clone())
    }
}

fn views(num_views: usize) -> MemoryViews {
    let opts = SynthOptions {
        width: 160,
        height: 120,
        num_views,
        seed: 11,
        scan_step_deg: 2.0,
        points_per_view: 300,
        ..SynthOptions::default()
    };
    MemoryViews {
        scene: generate(&opts).expect("synth"),
        loads: AtomicUsize::new(0),
    }
}

fn small_opts() -> ReconstructOptions {
    let mut o = ReconstructOptions {
        backbone_longer_side: 80,
        num_sources: 2,
        ..ReconstructOptions::default()
    };
    o.plane_sweep.num_depths = 24;
    o
}

fn bits(m: &Map2<f32>) -> Vec<u32> {
    m.as_slice().iter().map(|v| v.to_bits()).collect()
}

#[test]
fn holding_one_image_gives_the_bits_of_holding_every_image() {
    let all = views(6);
    let one = views(6);
    let o_all = ReconstructOptions {
        images_in_memory: Some(usize::MAX),
        ..small_opts()
    };
    let o_one = ReconstructOptions {
        images_in_memory: Some(1),
        ..small_opts()
    };
    let a = reconstruct(&all, &o_all, &NoProgress).expect("all held");
    let b = reconstruct(&one, &o_one, &NoProgress).expect("one held");
    assert!(
        a.cloud.positions.len() > 1000,
        "{}",
        a.cloud.positions.len()
    );
    assert_eq!(a.cloud, b.cloud);
    // holding all, each image is read once, and once more for its colours (the held images are
    // grey; fusion reads the colours); holding one, the grey images are read again too
    assert_eq!(all.loads.load(Ordering::Relaxed), 6 + 6);
    assert!(one.loads.load(Ordering::Relaxed) > 6 + 6 + 6);
}

/// Every view's final maps and the fused cloud of a run with bands of `strip_rows` rows.
fn run_in_bands(
    v: &MemoryViews,
    opts: &ReconstructOptions,
    strip_rows: Option<usize>,
) -> (Vec<ViewBits>, retrofit_fuse::FusedCloud) {
    let opts = ReconstructOptions {
        strip_rows,
        ..opts.clone()
    };
    let mut maps = Collect::default();
    let p = prepare(v, &opts, &NoProgress).expect("prepare");
    let r = finish_to_sink(&p, &opts, &NoProgress, &mut maps).expect("per-view stage");
    assert_eq!(r.views.iter().filter(|r| r.skipped.is_none()).count(), 6);
    let cloud = retrofit_pipeline::finish(&p, &opts, &NoProgress, None)
        .expect("finish")
        .cloud;
    (maps.0, cloud)
}

#[test]
fn bands_of_any_height_give_the_bits_of_one_band() {
    let v = views(6);
    // the default stage (polish on), and the smooth upsampling with the slanted polish, whose
    // plane fits read the coarse neighbourhood across band edges
    let mut smooth = ReconstructOptions {
        coarse_smooth_tolerance: Some(0.05),
        ..small_opts()
    };
    if let Some(p) = smooth.polish.as_mut() {
        p.slanted = true;
    }
    for opts in [small_opts(), smooth] {
        // 160x120 is under a band's default pixels: `None` is one band, the whole view
        let (whole, cloud) = run_in_bands(&v, &opts, Some(120));
        assert!(cloud.positions.len() > 1000, "{}", cloud.positions.len());
        // some pixels refined, some polished, some dropped: the maps are not trivial
        let depth = &whole[0].1;
        let finite = depth
            .iter()
            .filter(|b| f32::from_bits(**b).is_finite())
            .count();
        assert!(finite > depth.len() / 4 && finite < depth.len(), "{finite}");
        for rows in [None, Some(1), Some(7), Some(119), Some(500)] {
            let (maps, c) = run_in_bands(&v, &opts, rows);
            assert_eq!(maps, whole, "bands of {rows:?} rows");
            assert_eq!(c, cloud, "bands of {rows:?} rows");
        }
    }
}

#[test]
fn dense_mode_polishes_every_pixel_more_accurately_in_bands_of_any_height() {
    let v = views(6);
    let dense = ReconstructOptions {
        mode: retrofit_pipeline::Mode::Dense,
        dense_num_depths: 48,
        ..small_opts()
    };
    let sweep_only = ReconstructOptions {
        polish: None,
        ..dense.clone()
    };
    let (polished, _) = run_in_bands(&v, &dense, Some(120));
    let (swept, _) = run_in_bands(&v, &sweep_only, Some(120));
    // the share of each run's pixels within 0.5 % of the GT depth, and how many have a depth
    let names = v.scene.image_names();
    let score = |maps: &[ViewBits]| {
        let (mut good, mut finite, mut all) = (0usize, 0usize, 0usize);
        for (name, depth, _) in maps {
            let k = names.iter().position(|n| n == name).expect("a view");
            for (d, gt) in depth.iter().zip(v.scene.gt_depth[k].as_slice()) {
                let d = f32::from_bits(*d);
                all += 1;
                if d.is_finite() {
                    finite += 1;
                    good += usize::from((d / gt - 1.0).abs() < 0.005);
                }
            }
        }
        (good as f64 / finite as f64, finite as f64 / all as f64)
    };
    let ((ap, fp), (asw, fsw)) = (score(&polished), score(&swept));
    eprintln!("within 0.5 %: polished {ap:.3} of {fp:.3} kept; sweep {asw:.3} of {fsw:.3}");
    assert!(ap > asw + 0.05, "polished {ap} vs sweep {asw}");
    assert!(fp < fsw && fp > 0.4, "kept {fp} vs {fsw}");
    for rows in [None, Some(1), Some(13)] {
        let (maps, _) = run_in_bands(&v, &dense, rows);
        assert_eq!(maps, polished, "bands of {rows:?} rows");
    }
}

#[test]
fn a_band_of_no_rows_is_refused() {
    let opts = ReconstructOptions {
        strip_rows: Some(0),
        ..small_opts()
    };
    let err = opts.validate().expect_err("0 rows");
    assert!(err.to_string().contains("at least one row"), "{err}");
    assert!(
        ReconstructOptions {
            strip_rows: Some(1),
            ..small_opts()
        }
        .validate()
        .is_ok()
    );
    // the default: about a megapixel a band, at least one row
    let d = ReconstructOptions::default();
    assert_eq!(d.strip_rows_for(6144), 171);
    assert_eq!(d.strip_rows_for(1024), 1024);
    assert_eq!(d.strip_rows_for(usize::MAX), 1);
    assert_eq!(
        ReconstructOptions {
            strip_rows: Some(9),
            ..d
        }
        .strip_rows_for(6144),
        9
    );
}

/// A store of predictions in memory, counting what goes in and out.
#[derive(Default)]
struct MemoryStore {
    held: Mutex<HashMap<String, CachedPrediction>>,
    puts: AtomicUsize,
    gets: AtomicUsize,
}

impl CoarseCache for MemoryStore {
    fn get(&self, name: &str) -> Option<CachedPrediction> {
        self.gets.fetch_add(1, Ordering::Relaxed);
        self.held.lock().expect("lock").get(name).cloned()
    }
    fn put(&self, name: &str, prediction: &CachedPrediction) {
        self.puts.fetch_add(1, Ordering::Relaxed);
        self.held
            .lock()
            .expect("lock")
            .insert(name.to_string(), prediction.clone());
    }
}

/// A view's name and the bits of its final depth and confidence.
type ViewBits = (String, Vec<u32>, Vec<u32>);

/// Every view's final depth and confidence, by name.
#[derive(Default)]
struct Collect(Vec<ViewBits>);

impl ViewSink for Collect {
    fn wants(&self, _: &str) -> bool {
        true
    }
    fn done(&mut self, name: &str, d: &Map2<f32>, c: &Map2<f32>) -> Result<(), StoreError> {
        self.0.push((name.to_string(), bits(d), bits(c)));
        Ok(())
    }
    fn failed(&mut self, _: &str, _: &str) -> Result<(), StoreError> {
        Ok(())
    }
}

#[test]
fn predictions_put_into_a_store_and_read_back_give_the_same_maps() {
    let v = views(7);
    let opts = small_opts();
    let mut held = Collect::default();
    let p = prepare(&v, &opts, &NoProgress).expect("prepare");
    finish_to_sink(&p, &opts, &NoProgress, &mut held).expect("held");
    drop(p);

    let store = MemoryStore::default();
    let mut stored = Collect::default();
    let p = prepare_for(&v, &opts, &NoProgress, &|_| true, Some(&store)).expect("prepare");
    // every view predicted once, and put into the store as it was made
    assert_eq!(store.puts.load(Ordering::Relaxed), 7);
    let gets_before = store.gets.load(Ordering::Relaxed);
    finish_to_sink(&p, &opts, &NoProgress, &mut stored).expect("stored");
    // the per-view stage read predictions back from the store (only a few are held)
    assert!(store.gets.load(Ordering::Relaxed) > gets_before);
    assert_eq!(held.0.len(), 7);
    assert_eq!(held.0, stored.0);

    // a second run finds every prediction in the store and predicts none
    let p = prepare_for(&v, &opts, &NoProgress, &|_| true, Some(&store)).expect("again");
    assert_eq!(store.puts.load(Ordering::Relaxed), 7);
    let mut again = Collect::default();
    finish_to_sink(&p, &opts, &NoProgress, &mut again).expect("again");
    assert_eq!(held.0, again.0);
}

#[test]
fn a_store_that_loses_a_prediction_is_an_error_naming_the_view() {
    /// Takes every prediction and gives none back.
    struct Forgets;
    impl CoarseCache for Forgets {
        fn get(&self, _: &str) -> Option<CachedPrediction> {
            None
        }
        fn put(&self, _: &str, _: &CachedPrediction) {}
    }
    let v = views(8);
    let opts = ReconstructOptions {
        images_in_memory: Some(1),
        ..small_opts()
    };
    let p = prepare_for(&v, &opts, &NoProgress, &|_| true, Some(&Forgets)).expect("prepare");
    let err = finish_to_sink(&p, &opts, &NoProgress, &mut Collect::default())
        .expect_err("the predictions are gone");
    let msg = retrofit_core::error_chain(&err).to_string();
    assert!(msg.contains("can no longer be read"), "{msg}");
    assert!(
        v.scene
            .image_names()
            .iter()
            .any(|n| msg.contains(n.as_str())),
        "{msg}"
    );
}
