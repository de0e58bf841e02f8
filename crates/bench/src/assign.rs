//! The fixed assignment of work items to shards, balanced by a weight.
//!
//! Items are (name, weight) pairs: views weighted by their pixel count, benchmark pairs
//! (scene, configuration) by the scene's total pixel count (views × pixels). The assignment is
//! **greedy longest-processing-time** (LPT):
//!
//! 1. sort the items by weight, heaviest first, ties by name (byte order);
//! 2. give each in turn to the shard with the least weight so far, ties to the lowest index.
//!
//! It depends only on the names and weights, not on the order the items are given in, so every
//! shard of a job computes the same assignment independently. Every item goes to exactly one
//! shard. The heaviest shard is at most (4/3 − 1/(3N)) times the best possible (Graham's bound
//! for LPT), and at most the mean load plus the heaviest item. With more shards than items, the
//! surplus shards get nothing.

use crate::error::{BenchError, Result};
use std::collections::HashSet;

/// One work item: a unique name and a non-negative weight (its expected cost).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Item {
    pub name: String,
    pub weight: u64,
}

impl Item {
    pub fn new(name: impl Into<String>, weight: u64) -> Self {
        Self {
            name: name.into(),
            weight,
        }
    }
}

/// The shard of every item (`result[i]` for `items[i]`), for `count` ≥ 1 shards. Names must be
/// unique (they break ties, so two equal names would make the order ambiguous).
pub fn assign(items: &[Item], count: usize) -> Result<Vec<usize>> {
    if count == 0 {
        return Err(BenchError::Assignment(
            "the shard count must be at least 1".into(),
        ));
    }
    let mut seen = HashSet::new();
    if let Some(dup) = items.iter().find(|it| !seen.insert(it.name.as_str())) {
        return Err(BenchError::Assignment(format!(
            "two items are named {:?}",
            dup.name
        )));
    }
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| {
        let (a, b) = (&items[a], &items[b]);
        b.weight.cmp(&a.weight).then_with(|| a.name.cmp(&b.name))
    });
    let mut load = vec![0u128; count];
    let mut shard_of = vec![0usize; items.len()];
    for i in order {
        // the least loaded shard, the lowest index among equals
        let s = (0..count).min_by_key(|&s| (load[s], s)).unwrap_or(0);
        load[s] += u128::from(items[i].weight);
        shard_of[i] = s;
    }
    Ok(shard_of)
}

/// The indices (into `items`, in their given order) that shard `index` of `count` runs.
pub fn items_of(items: &[Item], index: usize, count: usize) -> Result<Vec<usize>> {
    let shard_of = assign(items, count)?;
    Ok((0..items.len()).filter(|&i| shard_of[i] == index).collect())
}

/// Total weight per shard of an assignment.
pub fn loads(items: &[Item], shard_of: &[usize], count: usize) -> Vec<u128> {
    let mut load = vec![0u128; count];
    for (it, &s) in items.iter().zip(shard_of) {
        load[s] += u128::from(it.weight);
    }
    load
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A seeded xorshift, so the instances are fixed.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    fn instance(rng: &mut Rng, n: usize, max_w: u64) -> Vec<Item> {
        (0..n)
            .map(|i| Item::new(format!("item{i:02}"), 1 + rng.next() % max_w))
            .collect()
    }

    /// The best makespan by brute force over every assignment.
    fn optimum(items: &[Item], count: usize) -> u128 {
        let n = items.len();
        let total = count.pow(n as u32);
        let mut best = u128::MAX;
        for code in 0..total {
            let mut load = vec![0u128; count];
            let mut c = code;
            for it in items {
                load[c % count] += u128::from(it.weight);
                c /= count;
            }
            best = best.min(load.into_iter().max().unwrap_or(0));
        }
        best
    }

    #[test]
    fn every_item_exactly_once_for_1_to_7_shards() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for n_items in [0, 1, 5, 6, 13, 40] {
            let items = instance(&mut rng, n_items, 1000);
            for count in 1..=7 {
                let shard_of = assign(&items, count).unwrap();
                assert_eq!(shard_of.len(), items.len());
                assert!(shard_of.iter().all(|&s| s < count));
                // the per-shard lists partition the items
                let mut all: Vec<usize> = (0..count)
                    .flat_map(|s| items_of(&items, s, count).unwrap())
                    .collect();
                all.sort_unstable();
                assert_eq!(all, (0..items.len()).collect::<Vec<_>>());
            }
        }
    }

    #[test]
    fn balance_is_within_the_lpt_bounds_of_the_brute_force_optimum() {
        let mut rng = Rng(12345);
        for round in 0..60 {
            let n_items = 1 + round % 8;
            let count = 1 + (round / 8) % 4;
            let items = instance(&mut rng, n_items, if round % 2 == 0 { 10 } else { 1000 });
            let shard_of = assign(&items, count).unwrap();
            let makespan = loads(&items, &shard_of, count).into_iter().max().unwrap();
            let opt = optimum(&items, count);
            // Graham: LPT ≤ (4/3 − 1/(3m)) OPT, i.e. 3m·LPT ≤ (4m − 1)·OPT
            let m = count as u128;
            assert!(
                3 * m * makespan <= (4 * m - 1) * opt,
                "{items:?} on {count}: LPT {makespan}, optimum {opt}"
            );
            // list scheduling: ≤ mean + heaviest
            let total: u128 = items.iter().map(|it| u128::from(it.weight)).sum();
            let heaviest = items.iter().map(|it| u128::from(it.weight)).max().unwrap();
            assert!(makespan * m <= total + m * heaviest);
        }
    }

    #[test]
    fn equal_weights_spread_evenly() {
        let items: Vec<Item> = (0..10).map(|i| Item::new(format!("v{i}"), 7)).collect();
        let count = 3;
        let sizes: Vec<usize> = (0..count)
            .map(|s| items_of(&items, s, count).unwrap().len())
            .collect();
        assert_eq!(sizes, vec![4, 3, 3]);
    }

    #[test]
    fn more_shards_than_items_leaves_the_surplus_empty() {
        let items = vec![Item::new("a", 5), Item::new("b", 9)];
        let shard_of = assign(&items, 5).unwrap();
        // heaviest first: b → 0, a → 1
        assert_eq!(shard_of, vec![1, 0]);
        for s in 2..5 {
            assert!(items_of(&items, s, 5).unwrap().is_empty());
        }
    }

    #[test]
    fn independent_of_the_input_order() {
        let mut rng = Rng(77);
        let items = instance(&mut rng, 12, 5);
        let mut reversed = items.clone();
        reversed.reverse();
        for count in 1..=7 {
            let a = assign(&items, count).unwrap();
            let b = assign(&reversed, count).unwrap();
            for (i, it) in items.iter().enumerate() {
                let j = reversed.iter().position(|r| r.name == it.name).unwrap();
                assert_eq!(a[i], b[j], "{} on {count} shards", it.name);
            }
        }
    }

    #[test]
    fn documented_order_on_a_small_case() {
        // weights 5, 5, 4, 3, 3 on 2 shards, sorted a5 b5 c4 d3 e3, loads after each:
        // a→0 (5,0), b→1 (5,5), c→0 (9,5), d→1 (9,8), e→1 (9,11)
        let items = ["d:3", "b:5", "e:3", "a:5", "c:4"]
            .iter()
            .map(|s| {
                let (n, w) = s.split_once(':').unwrap();
                Item::new(n, w.parse().unwrap())
            })
            .collect::<Vec<_>>();
        assert_eq!(assign(&items, 2).unwrap(), vec![1, 1, 1, 0, 0]);
    }

    #[test]
    fn bad_input() {
        assert!(assign(&[Item::new("a", 1)], 0).is_err());
        let dup = assign(&[Item::new("a", 1), Item::new("a", 2)], 2).unwrap_err();
        assert!(dup.to_string().contains("\"a\""), "{dup}");
    }
}
