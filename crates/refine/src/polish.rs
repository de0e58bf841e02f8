//! Full-resolution "polish" of depths that the refiner did not touch.
//!
//! In sparse mode most pixels keep the backbone's coarse depth (one plane step of 128 planes is
//! centimetres at a few metres, and the upsampling adds a staircase). The polish re-matches each
//! such pixel at full resolution over a handful of fronto-parallel planes around its current
//! depth only: the nearest plane of a lattice with `sub_steps` planes per coarse step, and
//! `radius` lattice steps either side (no neighbourhood, no re-centring, no wide search). It
//! uses the refiner's kernel ([`crate::refine_sparse`]'s ZNCC, warps shared by the pixels of a
//! tile), and keeps a pixel's polished depth only when the minimum is a clear one: inside the
//! window (both neighbours evaluated, so the parabola is fitted) and with a cost of at most
//! `max_cost`. Elsewhere the pixel's depth is NaN in the output (the caller keeps its own).
//!
//! As in the refiner, a pixel's result depends only on the pixel, its centre depth and the
//! sources, not on the tile or on which other pixels are polished, so the output is the same
//! at any thread count and tile size.

use crate::kernel::{PixelResult, RefStats, Refiner, Scratch};
use crate::{RefineError, RefineInput, RefineOptions};
use rayon::prelude::*;

/// A pixel to polish: its tile `(row, col)`, its `(row, col)` and its index in the input.
type Entry = ((usize, usize), (usize, usize), usize);

/// Options of [`polish_sparse`].
#[derive(Debug, Clone, PartialEq)]
pub struct PolishOptions {
    /// Lattice planes per coarse plane step, 1..=16.
    pub sub_steps: usize,
    /// Lattice steps searched on either side of the pixel's depth, 1..=16.
    pub radius: usize,
    /// ZNCC window side at full resolution (odd, 3..=31).
    pub window: usize,
    /// Aggregate as the mean of the best `best_k` source costs, ≥ 1.
    pub best_k: usize,
    /// Keep the polished depth only where its cost (1 − ZNCC) is at most this; in (0, 2].
    pub max_cost: f32,
    /// Work tiles of `tile × tile` full-resolution pixels (speed only, never a result), 4..=128.
    pub tile: usize,
    /// A minimum at the end of the window (the cost may fall further outside it) gets the
    /// window re-centred on it at most this many times, 0..=8.
    pub max_recentre: usize,
    /// What the caller does with a pixel whose polish was not accepted: true (default) drops it
    /// (no depth, so fusion never sees it), false keeps its depth. Not used by
    /// [`polish_sparse`].
    pub drop_rejected: bool,
}

impl Default for PolishOptions {
    fn default() -> Self {
        Self {
            sub_steps: 2,
            radius: 2,
            window: 7,
            best_k: 2,
            max_cost: 0.5,
            tile: 16,
            max_recentre: 2,
            drop_rejected: true,
        }
    }
}

impl PolishOptions {
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: String| Err(RefineError::InvalidOptions(m));
        if !(1..=16).contains(&self.sub_steps) {
            return bad(format!(
                "polish sub_steps = {} not in 1..=16",
                self.sub_steps
            ));
        }
        if !(1..=16).contains(&self.radius) {
            return bad(format!("polish radius = {} not in 1..=16", self.radius));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!(
                "polish window = {} must be odd in 3..=31",
                self.window
            ));
        }
        if self.best_k == 0 {
            return bad("polish best_k must be at least 1".into());
        }
        if !(self.max_cost > 0.0 && self.max_cost <= 2.0) {
            return bad(format!(
                "polish max_cost = {} must be in (0, 2]",
                self.max_cost
            ));
        }
        if self.max_recentre > 8 {
            return bad(format!("polish max_recentre = {} > 8", self.max_recentre));
        }
        if !(4..=128).contains(&self.tile) {
            return bad(format!("polish tile = {} not in 4..=128", self.tile));
        }
        Ok(())
    }

    /// The refiner options whose kernel the polish runs.
    fn kernel(&self) -> RefineOptions {
        RefineOptions {
            sub_steps: self.sub_steps,
            window: self.window,
            best_k: self.best_k,
            coarse_stride: 1,
            ..RefineOptions::default()
        }
    }
}

/// One entry per polished pixel, in the order of `input.selected`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolishOutput {
    /// The polished depth where it was accepted, NaN elsewhere.
    pub depth: Vec<f32>,
    /// The cost (1 − ZNCC) at the best candidate (NaN where none could be matched).
    pub best_cost: Vec<f32>,
    /// Pixels whose polished depth was accepted.
    pub accepted: usize,
}

/// Polishes the depths `centres[i]` of the pixels `input.selected[i]` (see the module docs);
/// `input.coarse` is not used. Deterministic; parallel over tiles.
pub fn polish_sparse(
    input: &RefineInput,
    centres: &[f32],
    opts: &PolishOptions,
) -> Result<PolishOutput, RefineError> {
    opts.validate()?;
    if centres.len() != input.selected.len() {
        return Err(RefineError::InvalidInput(format!(
            "{} centre depths for {} pixels",
            centres.len(),
            input.selected.len()
        )));
    }
    let kopts = opts.kernel();
    let refiner = Refiner::new(input, &kopts)?;
    let lattice = refiner.lattice;
    // pixels with a usable centre, by tile then row then column
    let t = opts.tile;
    let mut order: Vec<Entry> = input
        .selected
        .iter()
        .enumerate()
        .filter(|&(i, _)| lattice.index_of_depth(f64::from(centres[i])).is_some())
        .map(|(i, &(c, r))| {
            let (c, r) = (c as usize, r as usize);
            ((r / t, c / t), (r, c), i)
        })
        .collect();
    order.sort_unstable();
    let tiles: Vec<&[Entry]> = order.chunk_by(|a, b| a.0 == b.0).collect();
    let r = opts.radius;
    let results: Vec<Vec<(usize, PixelResult)>> = tiles
        .par_iter()
        .map_init(Scratch::default, |sc, tile| {
            let pixels: Vec<(usize, usize)> = tile.iter().map(|e| (e.1.1, e.1.0)).collect();
            let stats: Vec<RefStats> = pixels
                .iter()
                .map(|&(c, r)| refiner.ref_stats(c, r))
                .collect();
            let windows: Vec<(u32, u32)> = tile
                .iter()
                .map(|e| {
                    let k = lattice
                        .index_of_depth(f64::from(centres[e.2]))
                        .expect("filtered above");
                    refiner.window_around(k as u32, r)
                })
                .collect();
            let mut rs = refiner.search_windows(sc, &pixels, &stats, &windows);
            // a minimum at the window's end: walk the window towards it (each pixel on its
            // own, so the result does not depend on the tile)
            for _ in 0..opts.max_recentre {
                let idx: Vec<usize> = (0..rs.len())
                    .filter(|&i| {
                        let x = &rs[i];
                        x.at_window_end && x.cost.is_finite() && x.cost <= opts.max_cost
                    })
                    .collect();
                if idx.is_empty() {
                    break;
                }
                let px: Vec<(usize, usize)> = idx.iter().map(|&i| pixels[i]).collect();
                let st: Vec<RefStats> = idx.iter().map(|&i| stats[i]).collect();
                let wins: Vec<(u32, u32)> = idx
                    .iter()
                    .map(|&i| refiner.window_around(rs[i].k, r))
                    .collect();
                let again = refiner.search_windows(sc, &px, &st, &wins);
                for (&i, x) in idx.iter().zip(again) {
                    // the window around the old best holds it, so the new best is as good
                    // or better; the same lattice plane is now an interior minimum (with
                    // its parabola), and the walk stops there
                    if x.better_than(&rs[i]) || x.k == rs[i].k {
                        rs[i] = x;
                    }
                }
            }
            tile.iter().map(|e| e.2).zip(rs).collect()
        })
        .collect();
    let n = input.selected.len();
    let mut out = PolishOutput {
        depth: vec![f32::NAN; n],
        best_cost: vec![f32::NAN; n],
        accepted: 0,
    };
    for (i, res) in results.into_iter().flatten() {
        out.best_cost[i] = res.cost;
        if !res.at_window_end && res.cost.is_finite() && res.cost <= opts.max_cost {
            out.depth[i] = res.depth;
            out.accepted += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_validation() {
        assert!(PolishOptions::default().validate().is_ok());
        for o in [
            PolishOptions {
                sub_steps: 0,
                ..Default::default()
            },
            PolishOptions {
                radius: 0,
                ..Default::default()
            },
            PolishOptions {
                radius: 17,
                ..Default::default()
            },
            PolishOptions {
                window: 6,
                ..Default::default()
            },
            PolishOptions {
                best_k: 0,
                ..Default::default()
            },
            PolishOptions {
                max_cost: 0.0,
                ..Default::default()
            },
            PolishOptions {
                max_cost: f32::NAN,
                ..Default::default()
            },
            PolishOptions {
                tile: 2,
                ..Default::default()
            },
        ] {
            assert!(o.validate().is_err(), "{o:?}");
        }
    }
}
