//! A small least-recently-used cache of shared values, for the views' images and predictions
//! that a run loads again on demand instead of holding them all.

use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

/// At most `capacity` values; the least recently used goes first. What is held changes the
/// memory and the time only: the values are loaded again, the same, when they are asked for.
pub(crate) struct Lru<K, V> {
    capacity: usize,
    /// Most recently used last.
    held: Mutex<Vec<(K, Arc<V>)>>,
}

impl<K: Copy + PartialEq, V> Lru<K, V> {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            held: Mutex::new(Vec::new()),
        }
    }

    fn held(&self) -> MutexGuard<'_, Vec<(K, Arc<V>)>> {
        // every change is one call under the lock: a panic elsewhere leaves the list whole
        self.held.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The value of `key`: the held one, or `load()`'s (then held).
    pub(crate) fn get_or_load<E>(
        &self,
        key: K,
        load: impl FnOnce() -> Result<V, E>,
    ) -> Result<Arc<V>, E> {
        {
            let mut held = self.held();
            if let Some(k) = held.iter().position(|(j, _)| *j == key) {
                let entry = held.remove(k);
                let v = Arc::clone(&entry.1);
                held.push(entry);
                return Ok(v);
            }
        }
        // loaded without the lock, so that values are loaded side by side
        let v = Arc::new(load()?);
        self.insert(key, Arc::clone(&v));
        Ok(v)
    }

    /// Hold `value` as `key`'s.
    pub(crate) fn insert(&self, key: K, value: Arc<V>) {
        let mut held = self.held();
        held.retain(|(j, _)| *j != key);
        held.push((key, value));
        let excess = held.len().saturating_sub(self.capacity);
        held.drain(..excess);
    }

    /// The keys held now, least recently used first.
    #[cfg(test)]
    pub(crate) fn keys(&self) -> Vec<K> {
        self.held().iter().map(|(k, _)| *k).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_the_most_recently_used_and_loads_the_others_again() {
        let lru: Lru<u32, u32> = Lru::new(2);
        let loads = std::cell::Cell::new(0);
        let get = |k: u32| {
            *lru.get_or_load(k, || {
                loads.set(loads.get() + 1);
                Ok::<_, ()>(10 * k)
            })
            .expect("load")
        };
        assert_eq!((get(0), get(1)), (0, 10));
        assert_eq!(loads.get(), 2);
        assert_eq!(get(0), 0); // held: not loaded again
        assert_eq!(loads.get(), 2);
        assert_eq!(lru.keys(), vec![1, 0]);
        assert_eq!(get(2), 20); // 1, the least recently used, goes
        assert_eq!(lru.keys(), vec![0, 2]);
        assert_eq!(get(1), 10);
        assert_eq!(loads.get(), 4);
        assert_eq!(lru.keys(), vec![2, 1]);
    }

    #[test]
    fn a_failed_load_holds_nothing_and_says_why() {
        let lru: Lru<u32, u32> = Lru::new(3);
        assert_eq!(lru.get_or_load(5, || Err("gone")).err(), Some("gone"));
        assert!(lru.keys().is_empty());
    }

    #[test]
    fn inserting_a_held_key_replaces_it() {
        let lru: Lru<u32, u32> = Lru::new(2);
        lru.insert(1, Arc::new(1));
        lru.insert(2, Arc::new(2));
        lru.insert(1, Arc::new(100));
        assert_eq!(lru.keys(), vec![2, 1]);
        assert_eq!(
            *lru.get_or_load(1, || Err::<u32, ()>(())).expect("held"),
            100
        );
    }
}
