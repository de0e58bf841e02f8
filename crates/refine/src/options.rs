//! [`RefineOptions`]: the sparse refiner's options, defaults and validation.

use crate::RefineError;

/// Options of the sparse refiner.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Search ±`radius_steps` coarse plane steps around each coarse depth.
    pub radius_steps: usize,
    /// Candidate planes per coarse step (the lattice is `1 / sub_steps` of the coarse spacing),
    /// 1..=64.
    pub sub_steps: usize,
    /// Take candidate depths from the pixel's low-resolution cell and its neighbours within this
    /// many cells (1 = the 3×3 neighbourhood), 0..=4.
    pub neighbourhood: usize,
    /// The neighbours' depths are searched ±`neighbour_radius_steps` coarse steps (the cell's
    /// own depth ±`radius_steps`): they only have to bring the right surface in reach; the fine
    /// step and the re-centring do the rest. 0..=`radius_steps`.
    pub neighbour_radius_steps: usize,
    /// ZNCC window side at full resolution (odd, 3..=31).
    pub window: usize,
    /// Aggregate as the mean of the best `best_k` source costs, ≥ 1.
    pub best_k: usize,
    /// Pixels whose best local cost (1 − ZNCC) is above this (a genuinely poor local best) are
    /// searched over all coarse planes too; ≥ 2 disables the wide search.
    pub wide_search_threshold: f32,
    /// The wide search scores every `wide_stride`-th coarse plane, then searches
    /// ±`wide_stride` coarse steps (at least ±`radius_steps`) around the best, 1..=8.
    pub wide_stride: usize,
    /// ... and whose reference window is textured: its intensity standard deviation (grey
    /// levels in [0, 1]) is at least this. On weak texture ZNCC is noise everywhere, so a wider
    /// search finds no better match, only a different random one; ≥ 0.
    pub wide_search_min_std: f32,
    /// A well-matched best candidate at the end of its window gets its window re-centred on
    /// it at most this many times (the minimum may lie just outside), 0..=8.
    pub max_recentre: usize,
    /// Softmax temperature over `−cost`, > 0.
    pub temperature: f32,
    /// Coarse-to-fine search: the candidate windows are first evaluated every `coarse_stride`
    /// lattice steps (on the global grid of multiples of it, so that neighbouring windows share
    /// candidates), then each pixel searches the `coarse_stride − 1` steps on either side of
    /// its best. 1 evaluates every lattice step (exhaustive); 1..=`sub_steps`.
    pub coarse_stride: usize,
    /// Work tiles of `tile_cells × tile_cells` low-resolution cells: the cells of a tile that
    /// need the same candidate plane share one warped patch of it. Changes only the speed,
    /// never a result; 1..=8.
    pub tile_cells: usize,
    /// Slanted support planes (issue 13's lever 1, as the polish's
    /// [`crate::PolishOptions::slanted`]): after the fronto-parallel search, a pixel with a
    /// result whose low-resolution cell's 3×3 coarse neighbourhood fits a slanted plane (a
    /// non-zero rounded slope, not grazing; the polish's default slope quantum, grazing limit
    /// and fit tolerance) is searched again with windows warped by that plane, ±one coarse step
    /// around the plane through its depth (re-centred as above), and takes the slanted depth
    /// and cost where that minimum is interior and costs less. Its entropy and confidence stay
    /// those of the fronto-parallel candidates (the gate's inputs).
    pub slanted: bool,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            radius_steps: 2,
            sub_steps: 4,
            neighbourhood: 1,
            neighbour_radius_steps: 1,
            window: 7,
            best_k: 2,
            wide_search_threshold: 0.3,
            wide_search_min_std: 0.02,
            wide_stride: 2,
            max_recentre: 2,
            temperature: 0.05,
            coarse_stride: 2,
            tile_cells: 2,
            slanted: false,
        }
    }
}

impl RefineOptions {
    pub fn validate(&self) -> Result<(), RefineError> {
        let bad = |m: String| Err(RefineError::InvalidOptions(m));
        if !(1..=64).contains(&self.sub_steps) {
            return bad(format!("sub_steps = {} not in 1..=64", self.sub_steps));
        }
        if self.radius_steps > 64 {
            return bad(format!("radius_steps = {} > 64", self.radius_steps));
        }
        if self.neighbourhood > 4 {
            return bad(format!("neighbourhood = {} > 4", self.neighbourhood));
        }
        if self.neighbour_radius_steps > self.radius_steps {
            return bad(format!(
                "neighbour_radius_steps = {} > radius_steps = {}",
                self.neighbour_radius_steps, self.radius_steps
            ));
        }
        if !(1..=8).contains(&self.tile_cells) {
            return bad(format!("tile_cells = {} not in 1..=8", self.tile_cells));
        }
        if !(1..=8).contains(&self.wide_stride) {
            return bad(format!("wide_stride = {} not in 1..=8", self.wide_stride));
        }
        if self.window.is_multiple_of(2) || !(3..=31).contains(&self.window) {
            return bad(format!("window = {} must be odd in 3..=31", self.window));
        }
        if self.max_recentre > 8 {
            return bad(format!("max_recentre = {} > 8", self.max_recentre));
        }
        if self.best_k == 0 {
            return bad("best_k must be at least 1".into());
        }
        if self.wide_search_threshold.is_nan() || self.wide_search_threshold < 0.0 {
            return bad(format!(
                "wide_search_threshold = {} must be ≥ 0",
                self.wide_search_threshold
            ));
        }
        if !(self.wide_search_min_std.is_finite() && self.wide_search_min_std >= 0.0) {
            return bad(format!(
                "wide_search_min_std = {} must be finite and ≥ 0",
                self.wide_search_min_std
            ));
        }
        if !(1..=self.sub_steps).contains(&self.coarse_stride) {
            return bad(format!(
                "coarse_stride = {} not in 1..=sub_steps ({})",
                self.coarse_stride, self.sub_steps
            ));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(format!(
                "temperature = {} must be finite and > 0",
                self.temperature
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_validation() {
        assert!(RefineOptions::default().validate().is_ok());
        for o in [
            RefineOptions {
                window: 4,
                ..Default::default()
            },
            RefineOptions {
                sub_steps: 0,
                ..Default::default()
            },
            RefineOptions {
                neighbour_radius_steps: 3,
                ..Default::default()
            },
            RefineOptions {
                wide_stride: 0,
                ..Default::default()
            },
            RefineOptions {
                tile_cells: 0,
                ..Default::default()
            },
            RefineOptions {
                tile_cells: 9,
                ..Default::default()
            },
            RefineOptions {
                best_k: 0,
                ..Default::default()
            },
            RefineOptions {
                temperature: f32::NAN,
                ..Default::default()
            },
            RefineOptions {
                wide_search_threshold: f32::NAN,
                ..Default::default()
            },
        ] {
            assert!(o.validate().is_err(), "{o:?}");
        }
    }
}
