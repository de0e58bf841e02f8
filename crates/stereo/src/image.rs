//! Gray conversion and area (box) resampling.

use rayon::prelude::*;
use retrofit_core::Map2;

/// BT.601 luma weights.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// 8-bit RGB to gray in [0, 1] (BT.601 luma of the stored values, no gamma handling).
pub fn rgb_to_gray(rgb: &Map2<[u8; 3]>) -> Map2<f32> {
    rgb.map(|p| {
        (LUMA[0] * f32::from(p[0]) + LUMA[1] * f32::from(p[1]) + LUMA[2] * f32::from(p[2])) / 255.0
    })
}

/// RGB in [0, 1] to gray in [0, 1] (BT.601 luma weights).
pub fn rgb_f32_to_gray(rgb: &Map2<[f32; 3]>) -> Map2<f32> {
    rgb.map(|p| LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2])
}

/// For each output index, the input indices and weights of its footprint (weights sum to 1).
/// Output pixel `o` covers the input interval `[o·s, (o+1)·s)` with `s = n_in / n_out`, which
/// keeps pixel centres aligned under the (0.5, 0.5) convention. When upsampling (`s < 1`) the
/// footprint is a fraction of one input pixel, i.e. nearest-neighbour.
fn area_taps(n_in: usize, n_out: usize) -> Vec<Vec<(usize, f32)>> {
    let s = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let lo = o as f64 * s;
            let hi = (lo + s).min(n_in as f64);
            let first = (lo.floor() as usize).min(n_in - 1);
            let last = ((hi.ceil() as usize).max(first + 1)).min(n_in);
            let mut taps: Vec<(usize, f32)> = (first..last)
                .map(|i| {
                    let a = lo.max(i as f64);
                    let b = hi.min(i as f64 + 1.0);
                    (i, (b - a).max(0.0) as f32)
                })
                .filter(|&(_, w)| w > 0.0)
                .collect();
            if taps.is_empty() {
                taps.push((first, 1.0));
            }
            let sum: f32 = taps.iter().map(|t| t.1).sum();
            taps.iter_mut().for_each(|t| t.1 /= sum);
            taps
        })
        .collect()
}

/// Area (box) resampling to `width × height`: every output pixel is the mean of the input area
/// it covers (fractional pixel coverage weighted exactly). Separable, parallel over rows.
/// An empty input or output size gives an empty / zero-filled map.
pub fn resize_area(img: &Map2<f32>, width: usize, height: usize) -> Map2<f32> {
    let (w_in, h_in) = (img.width(), img.height());
    if w_in == 0 || h_in == 0 || width == 0 || height == 0 {
        return Map2::filled(width, height, 0.0);
    }
    if w_in == width && h_in == height {
        return img.clone();
    }
    let col_taps = area_taps(w_in, width);
    let row_taps = area_taps(h_in, height);
    // horizontal pass: h_in rows × width
    let mut tmp = vec![0.0f32; h_in * width];
    tmp.par_chunks_mut(width).enumerate().for_each(|(r, out)| {
        let src = img.row(r);
        for (o, taps) in out.iter_mut().zip(&col_taps) {
            *o = taps.iter().map(|&(i, w)| src[i] * w).sum();
        }
    });
    // vertical pass
    let mut data = vec![0.0f32; width * height];
    data.par_chunks_mut(width).enumerate().for_each(|(r, out)| {
        for &(i, w) in &row_taps[r] {
            let src = &tmp[i * width..(i + 1) * width];
            for (o, s) in out.iter_mut().zip(src) {
                *o += w * s;
            }
        }
    });
    Map2::from_fn(width, height, |c, r| data[r * width + c])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gray_of_pure_colours() {
        let rgb =
            Map2::from_vec(3, 1, vec![[255u8, 0, 0], [0, 255, 0], [255, 255, 255]]).expect("size");
        let g = rgb_to_gray(&rgb);
        assert!((g.get(0, 0) - 0.299).abs() < 1e-6);
        assert!((g.get(1, 0) - 0.587).abs() < 1e-6);
        assert!((g.get(2, 0) - 1.0).abs() < 1e-5);
        let f = Map2::from_vec(1, 1, vec![[0.5f32, 0.5, 0.5]]).expect("size");
        assert!((rgb_f32_to_gray(&f).get(0, 0) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn integer_factor_is_block_mean() {
        let img = Map2::from_fn(6, 4, |c, r| (r * 6 + c) as f32);
        let out = resize_area(&img, 3, 2);
        for r in 0..2 {
            for c in 0..3 {
                let mut s = 0.0;
                for dr in 0..2 {
                    for dc in 0..2 {
                        s += *img.get(2 * c + dc, 2 * r + dr);
                    }
                }
                assert!((out.get(c, r) - s / 4.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn fractional_factor_preserves_mean_and_constants() {
        let img = Map2::from_fn(7, 5, |c, r| ((c * 3 + r * 5) % 11) as f32);
        let out = resize_area(&img, 3, 2);
        let mean_in: f32 = img.as_slice().iter().sum::<f32>() / 35.0;
        let mean_out: f32 = out.as_slice().iter().sum::<f32>() / 6.0;
        assert!((mean_in - mean_out).abs() < 1e-4, "{mean_in} vs {mean_out}");
        let c = resize_area(&Map2::filled(10, 7, 0.25f32), 4, 3);
        assert!(c.as_slice().iter().all(|v| (v - 0.25).abs() < 1e-6));
        // 7 → 3: output pixel 0 covers [0, 7/3): pixels 0, 1 fully and 1/3 of pixel 2
        let row = Map2::from_vec(7, 1, vec![1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]).expect("size");
        let o = resize_area(&row, 3, 1);
        let want = (1.0 + 2.0 + 3.0 / 3.0) / (7.0 / 3.0);
        assert!((o.get(0, 0) - want).abs() < 1e-5);
    }
}
