//! Dense row-major per-view maps (depth, confidence, entropy, point maps, masks).

use crate::CoreError;
use serde::{Deserialize, Serialize};

/// Whether a depth map holds a depth: finite and > 0. NaN (the maps' "no depth"), ±∞ and
/// `<= 0` mark a pixel without one.
#[inline]
pub fn valid_depth(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// A dense `width × height` row-major array: `data[row * width + col]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Map2<T> {
    width: usize,
    height: usize,
    data: Vec<T>,
}

impl<T: Clone> Map2<T> {
    /// A map filled with `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }
}

impl<T> Map2<T> {
    /// Wrap a row-major buffer; its length must be `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Result<Self, CoreError> {
        if data.len() != width * height {
            return Err(CoreError::SizeMismatch {
                got_w: data.len(),
                got_h: 1,
                want_w: width,
                want_h: height,
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Build by calling `f(col, row)` for every pixel.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> T) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                data.push(f(c, r));
            }
        }
        Self {
            width,
            height,
            data,
        }
    }

    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }
    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }
    #[inline]
    pub fn len(&self) -> usize {
        self.data.len()
    }
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
    #[inline]
    pub fn as_slice(&self) -> &[T] {
        &self.data
    }
    #[inline]
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<T> {
        self.data
    }
    #[inline]
    pub fn get(&self, col: usize, row: usize) -> &T {
        &self.data[row * self.width + col]
    }
    #[inline]
    pub fn get_mut(&mut self, col: usize, row: usize) -> &mut T {
        &mut self.data[row * self.width + col]
    }
    #[inline]
    pub fn row(&self, row: usize) -> &[T] {
        &self.data[row * self.width..(row + 1) * self.width]
    }

    /// Apply `f` to every element.
    pub fn map<U>(&self, f: impl FnMut(&T) -> U) -> Map2<U> {
        Map2 {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(f).collect(),
        }
    }

    /// Checks that the size is `width × height`.
    pub fn check_size(&self, width: usize, height: usize) -> Result<(), CoreError> {
        if self.width != width || self.height != height {
            return Err(CoreError::SizeMismatch {
                got_w: self.width,
                got_h: self.height,
                want_w: width,
                want_h: height,
            });
        }
        Ok(())
    }
}

impl<T: Clone> Map2<T> {
    /// Nearest-neighbour upsampling (or resampling) to `width × height`, as the paper does for
    /// coarse predictions. Pixel centres are aligned with the (0.5, 0.5) convention: output
    /// pixel `c` reads input pixel `floor((c + 0.5) · w_in / w_out)`.
    pub fn resize_nearest(&self, width: usize, height: usize) -> Self {
        let cols = nearest_sources(self.width, width);
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            let src = self.row(nearest_source(r, self.height, height));
            data.extend(cols.iter().map(|&c| src[c].clone()));
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// Rows `rows` of [`Self::resize_nearest`]`(width, height)`, row-major into `out`
    /// (`width × rows.len()` values), without making the whole map.
    pub fn resize_nearest_rows(
        &self,
        (width, height): (usize, usize),
        rows: std::ops::Range<usize>,
        out: &mut [T],
    ) {
        let cols = nearest_sources(self.width, width);
        for (k, r) in rows.enumerate() {
            let src = self.row(nearest_source(r, self.height, height));
            for (o, &c) in out[k * width..(k + 1) * width].iter_mut().zip(&cols) {
                *o = src[c].clone();
            }
        }
    }
}

/// The input index that output index `i` of `n_out` reads from `n_in` in a nearest-neighbour
/// resampling: `floor((i + 0.5) · n_in / n_out)`, clamped.
#[inline]
fn nearest_source(i: usize, n_in: usize, n_out: usize) -> usize {
    (((i as f64 + 0.5) * n_in as f64 / n_out as f64) as usize).min(n_in - 1)
}

/// [`nearest_source`] of every output index.
fn nearest_sources(n_in: usize, n_out: usize) -> Vec<usize> {
    (0..n_out).map(|i| nearest_source(i, n_in, n_out)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_upsampling_replicates_cells() {
        let m = Map2::from_fn(2, 2, |c, r| (r * 2 + c) as u8);
        let up = m.resize_nearest(4, 6);
        assert_eq!(up.row(0), &[0, 0, 1, 1]);
        assert_eq!(up.row(2), &[0, 0, 1, 1]);
        assert_eq!(up.row(3), &[2, 2, 3, 3]);
        assert_eq!(up.row(5), &[2, 2, 3, 3]);
        // resampling to the same size is the identity
        assert_eq!(m.resize_nearest(2, 2), m);
    }

    #[test]
    fn size_checks() {
        assert!(Map2::from_vec(3, 2, vec![0.0f32; 5]).is_err());
        let m = Map2::filled(3, 2, 1.0f32);
        assert!(m.check_size(3, 2).is_ok());
        assert!(m.check_size(2, 3).is_err());
    }
}
