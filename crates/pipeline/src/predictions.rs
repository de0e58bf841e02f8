//! The backbone's predictions of a run's views: held in memory, or (a metric backbone in
//! sparse mode, with a depth folder) put into the folder's cache of coarse predictions as each
//! view is predicted, and read back, a few at a time, when a stage needs them. So the run's
//! memory does not grow with the number of views.

use crate::PipelineError;
use crate::lru::Lru;
use crate::run::CoarseCache;
use retrofit_core::{BackboneView, Camera, Map2, Rigid3, UncertaintySource};
use retrofit_io::coarse_cache::CachedPrediction;
use std::sync::Arc;

/// Where a view's prediction is.
pub(crate) enum Slot {
    /// In memory.
    Held(Arc<BackboneView>),
    /// In the store, read back on demand.
    Stored,
    /// The backbone has none for the view, for this reason.
    Failed(String),
}

impl From<Result<BackboneView, String>> for Slot {
    fn from(p: Result<BackboneView, String>) -> Self {
        match p {
            Ok(bv) => Slot::Held(Arc::new(bv)),
            Err(why) => Slot::Failed(why),
        }
    }
}

/// The frame a view's prediction is made in: its calibrated camera at the backbone's
/// resolution and its pose (a stored prediction is checked against it).
#[derive(Debug, Clone)]
pub(crate) struct Frame {
    pub(crate) name: String,
    pub(crate) camera: Camera,
    pub(crate) cam_from_world: Rigid3,
}

/// Every loaded view's prediction.
pub(crate) struct Predictions<'s> {
    pub(crate) slots: Vec<Slot>,
    pub(crate) frames: Vec<Frame>,
    store: Option<&'s dyn CoarseCache>,
    held: Lru<usize, BackboneView>,
}

impl<'s> Predictions<'s> {
    /// `slots` (one a view, in the order of `frames`); [`Slot::Stored`] ones are read from
    /// `store`, at most `capacity` of them held at once.
    pub(crate) fn new(
        slots: Vec<Slot>,
        frames: Vec<Frame>,
        store: Option<&'s dyn CoarseCache>,
        capacity: usize,
    ) -> Self {
        Self {
            slots,
            frames,
            store,
            held: Lru::new(capacity),
        }
    }

    /// Hold view `i`'s stored prediction `bv` (just made: it is likely to be read soon).
    pub(crate) fn hold(&self, i: usize, bv: Arc<BackboneView>) {
        self.held.insert(i, bv);
    }

    /// View `i`'s prediction, or why the backbone has none; an error where a stored one
    /// cannot be read back.
    pub(crate) fn get(&self, i: usize) -> Result<Result<Arc<BackboneView>, &str>, PipelineError> {
        match &self.slots[i] {
            Slot::Held(bv) => Ok(Ok(Arc::clone(bv))),
            Slot::Failed(why) => Ok(Err(why)),
            Slot::Stored => {
                let frame = &self.frames[i];
                self.held
                    .get_or_load(i, || {
                        self.store
                            .and_then(|s| s.get(&frame.name))
                            .and_then(|c| from_cached(c, frame, i))
                            .ok_or_else(|| PipelineError::Store {
                                view: frame.name.clone(),
                                source: "its coarse prediction, stored in the depth folder \
                                         earlier in this run, can no longer be read there"
                                    .into(),
                            })
                    })
                    .map(Ok)
            }
        }
    }
}

/// A prediction as the cache keeps it: every map (the camera and the pose are the input's,
/// so a prediction with another camera or pose is not cached), with the uncertainty's source
/// as the tag.
pub(crate) fn to_cached(bv: &BackboneView, frame: &Frame) -> Option<CachedPrediction> {
    use retrofit_io::coarse_cache::CachedMap;
    if frame.camera != bv.camera || frame.cam_from_world != bv.cam_from_world {
        return None;
    }
    let one = |name: String, m: &Map2<f32>| CachedMap {
        name,
        width: m.width(),
        height: m.height(),
        channels: 1,
        data: m.as_slice().to_vec(),
    };
    let mut maps = vec![
        one("depth".into(), &bv.depth),
        CachedMap {
            name: "points".into(),
            width: bv.points.width(),
            height: bv.points.height(),
            channels: 3,
            data: bv.points.as_slice().iter().flatten().copied().collect(),
        },
        one("confidence".into(), &bv.confidence),
        one("entropy".into(), &bv.entropy),
    ];
    for (name, m) in &bv.extras {
        if name.is_empty() || name.contains(char::is_whitespace) {
            return None;
        }
        maps.push(one(format!("extra:{name}"), m));
    }
    let tag = match bv.uncertainty_source {
        UncertaintySource::LogitEntropy { channels } => format!("logit-entropy {channels}"),
        UncertaintySource::Confidence => "confidence".into(),
    };
    Some(CachedPrediction { tag, maps })
}

/// A prediction rebuilt from the cache ([`to_cached`]), or `None` when the entry does not fit
/// view `index`'s frame.
pub(crate) fn from_cached(
    c: CachedPrediction,
    frame: &Frame,
    index: usize,
) -> Option<BackboneView> {
    let (camera, cam_from_world) = (frame.camera.clone(), frame.cam_from_world);
    let uncertainty_source = match c.tag.split_once(' ') {
        Some(("logit-entropy", n)) => UncertaintySource::LogitEntropy {
            channels: n.parse().ok()?,
        },
        None if c.tag == "confidence" => UncertaintySource::Confidence,
        _ => return None,
    };
    let mut maps = c.maps.into_iter();
    fn one(
        maps: &mut impl Iterator<Item = retrofit_io::coarse_cache::CachedMap>,
        name: &str,
    ) -> Option<Map2<f32>> {
        let m = maps.next()?;
        (m.name == name && m.channels == 1)
            .then(|| Map2::from_vec(m.width, m.height, m.data).ok())
            .flatten()
    }
    let depth = one(&mut maps, "depth")?;
    let points = {
        let m = maps.next()?;
        if m.name != "points" || m.channels != 3 {
            return None;
        }
        let px: Vec<[f32; 3]> = m.data.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Map2::from_vec(m.width, m.height, px).ok()?
    };
    let confidence = one(&mut maps, "confidence")?;
    let entropy = one(&mut maps, "entropy")?;
    let mut extras = Vec::new();
    for m in maps {
        let name = m.name.strip_prefix("extra:")?.to_string();
        if m.channels != 1 {
            return None;
        }
        extras.push((name, Map2::from_vec(m.width, m.height, m.data).ok()?));
    }
    if (depth.width(), depth.height())
        != (frame.camera.width as usize, frame.camera.height as usize)
    {
        return None;
    }
    Some(BackboneView {
        index,
        depth,
        points,
        confidence,
        entropy,
        uncertainty_source,
        camera,
        cam_from_world,
        extras,
    })
}
