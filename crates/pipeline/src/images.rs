//! The views' full-resolution grey images, loaded from the [`ViewSource`] on demand and a few of
//! them held ([`Lru`]), so that a run holds the images of the views it works on, not of every
//! view. The per-view stage reads only grey (the refiner and the polish match grey windows);
//! the colours, which fusion and the kept maps read, are loaded again where they are needed
//! ([`crate::run`]'s `Prepared::rgb`), never held here.

use crate::lru::Lru;
use retrofit_core::{Map2, ViewSource};

/// The views' grey images by image id, `capacity` views held at once, and as many views' RGB
/// at the backbone's resolution (the backbone's input, while the backbone runs).
pub(crate) struct ImageCache<'s> {
    pub(crate) source: &'s dyn ViewSource,
    pub(crate) held: Lru<u32, Map2<f32>>,
    pub(crate) low: Lru<u32, Map2<[u8; 3]>>,
}

impl<'s> ImageCache<'s> {
    pub(crate) fn new(source: &'s dyn ViewSource, capacity: usize) -> Self {
        Self {
            source,
            held: Lru::new(capacity),
            low: Lru::new(capacity),
        }
    }
}
