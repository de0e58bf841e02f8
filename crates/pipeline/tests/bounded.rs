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
    // holding all, each image is read once; holding one, the images are read again
    assert_eq!(all.loads.load(Ordering::Relaxed), 6);
    assert!(one.loads.load(Ordering::Relaxed) > 6 + 6);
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

/// Every view's final depth and confidence, by name.
#[derive(Default)]
struct Collect(Vec<(String, Vec<u32>, Vec<u32>)>);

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
