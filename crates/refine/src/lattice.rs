//! The inverse-depth lattice of candidate planes (coarse planes subdivided `sub_steps` times).

/// The inverse-depth lattice: `rho(k) = rho0 + k · step`, `k ∈ 0..len`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lattice {
    pub(crate) rho0: f64,
    pub(crate) step: f64,
    pub(crate) len: usize,
    pub(crate) sub: usize,
}

impl Lattice {
    pub(crate) fn index_of_depth(&self, z: f64) -> Option<usize> {
        if !(z.is_finite() && z > 0.0) {
            return None;
        }
        let k = ((1.0 / z - self.rho0) / self.step).round();
        Some(k.clamp(0.0, (self.len - 1) as f64) as usize)
    }
    /// Sorted, de-duplicated `[k − r, k + r]` windows around `centres` `(k, r)`, clipped.
    pub(crate) fn windows(&self, centres: &[(usize, usize)]) -> Vec<u32> {
        let mut v: Vec<u32> = Vec::new();
        for &(k, r) in centres {
            let lo = k.saturating_sub(r);
            let hi = (k + r).min(self.len - 1);
            v.extend((lo..=hi).map(|x| x as u32));
        }
        v.sort_unstable();
        v.dedup();
        v
    }
    /// Sorted, de-duplicated multiples of `stride` covering each `[k − r, k + r]` of `centres`
    /// `(k, r)` (the nearest multiples outside it included), clipped to the lattice.
    pub(crate) fn grid_windows(&self, centres: &[(usize, usize)], stride: usize) -> Vec<u32> {
        let last = self.len - 1;
        let mut v: Vec<u32> = Vec::new();
        for &(k, r) in centres {
            let lo = k.saturating_sub(r) / stride * stride;
            let hi = (k + r).div_ceil(stride) * stride;
            v.extend((lo..=hi).step_by(stride).map(|x| x.min(last) as u32));
        }
        v.sort_unstable();
        v.dedup();
        v
    }
    /// Every `stride`-th coarse plane.
    pub(crate) fn coarse(&self, stride: usize) -> Vec<u32> {
        (0..self.len)
            .step_by(self.sub * stride)
            .map(|x| x as u32)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_windows_and_indices() {
        let l = Lattice {
            rho0: 0.5,
            step: -0.01,
            len: 41,
            sub: 4,
        };
        assert_eq!(l.index_of_depth(1.0 / 0.4), Some(10));
        assert_eq!(l.index_of_depth(100.0), Some(40));
        assert_eq!(l.index_of_depth(f64::NAN), None);
        assert_eq!(l.windows(&[(1, 2), (3, 2)]), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(l.windows(&[(40, 1)]), vec![39, 40]);
        // a radius per centre
        assert_eq!(
            l.windows(&[(10, 2), (20, 1)]),
            vec![8, 9, 10, 11, 12, 19, 20, 21]
        );
        assert_eq!(
            l.grid_windows(&[(10, 2), (20, 1)], 2),
            vec![8, 10, 12, 18, 20, 22]
        );
        assert_eq!(l.coarse(1).len(), 11);
        assert_eq!(l.coarse(2), vec![0, 8, 16, 24, 32, 40]);
    }
}
