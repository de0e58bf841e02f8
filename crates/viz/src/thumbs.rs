//! Small images: nearest resampling, colour maps and in-memory PNG encoding.

use crate::VizError;
use image::ImageEncoder;
use retrofit_core::Map2;

/// `m` resampled (nearest, at pixel centres) to `w × h`.
pub fn resample_nearest<T: Copy>(m: &Map2<T>, w: usize, h: usize) -> Map2<T> {
    if m.width() == w && m.height() == h {
        return m.clone();
    }
    let (sw, sh) = (m.width(), m.height());
    let xs: Vec<usize> = (0..w)
        .map(|x| (((x as f64 + 0.5) * sw as f64 / w as f64) as usize).min(sw - 1))
        .collect();
    Map2::from_fn(w, h, |x, y| {
        let sy = (((y as f64 + 0.5) * sh as f64 / h as f64) as usize).min(sh - 1);
        *m.get(xs[x], sy)
    })
}

/// The size with at most `max_side` pixels on the longer side, keeping the aspect ratio (the
/// size itself when it already fits).
pub fn fit(w: usize, h: usize, max_side: usize) -> (usize, usize) {
    let longer = w.max(h);
    if longer <= max_side || longer == 0 {
        return (w, h);
    }
    let s = max_side as f64 / longer as f64;
    (
        ((w as f64 * s).round() as usize).max(1),
        ((h as f64 * s).round() as usize).max(1),
    )
}

/// `m` shrunk (nearest) to at most `max_side` on its longer side.
pub fn shrink<T: Copy>(m: &Map2<T>, max_side: usize) -> Map2<T> {
    let (w, h) = fit(m.width(), m.height(), max_side);
    resample_nearest(m, w, h)
}

/// A scalar map coloured over `range` (clamped; `valid(v)` false → black), in the turbo-like map
/// of the dump PNGs.
pub fn colour(m: &Map2<f32>, range: (f32, f32), valid: impl Fn(f32) -> bool) -> Map2<[u8; 3]> {
    let (lo, hi) = range;
    let span = hi - lo;
    m.map(|&v| {
        if !valid(v) {
            [0, 0, 0]
        } else if span > 0.0 && span.is_finite() {
            retrofit_io::depth::colormap((v - lo) / span)
        } else {
            retrofit_io::depth::colormap(0.5)
        }
    })
}

/// A mask: true white, false black.
pub fn mask(m: &Map2<bool>) -> Map2<[u8; 3]> {
    m.map(|&b| if b { [255; 3] } else { [0; 3] })
}

/// The 2nd–98th percentile of the valid (finite, > 0) values, the colour range of depth maps.
pub fn depth_range(d: &Map2<f32>) -> Option<(f32, f32)> {
    let v: Vec<f64> = d
        .as_slice()
        .iter()
        .filter(|x| x.is_finite() && **x > 0.0)
        .map(|&x| f64::from(x))
        .collect();
    retrofit_core::scene::percentile_range(&v, 2.0, 98.0).map(|(a, b)| (a as f32, b as f32))
}

/// An RGB image encoded as PNG in memory.
pub fn png_rgb(m: &Map2<[u8; 3]>) -> Result<Vec<u8>, VizError> {
    let (Ok(w), Ok(h)) = (u32::try_from(m.width()), u32::try_from(m.height())) else {
        return Err(VizError::Encode(format!(
            "{}×{} is too large for PNG",
            m.width(),
            m.height()
        )));
    };
    if w == 0 || h == 0 {
        return Err(VizError::Encode(format!(
            "cannot encode an empty {w}×{h} PNG"
        )));
    }
    let bytes: Vec<u8> = m.as_slice().iter().flatten().copied().collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&bytes, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| VizError::Encode(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_resampling_picks_the_pixel_under_each_centre() {
        let m = Map2::from_fn(4, 2, |x, y| (x + 10 * y) as u8);
        let s = resample_nearest(&m, 2, 1);
        // Centres at x = 1 and 3 of the 4-wide source (0.5 → 1.0 · 2), row 1 of 2.
        assert_eq!(s.as_slice(), &[11, 13]);
        assert_eq!(fit(3072, 2048, 256), (256, 171));
        assert_eq!(fit(100, 50, 256), (100, 50));
    }

    #[test]
    fn png_round_trips() {
        let m = Map2::from_fn(3, 2, |x, y| [x as u8 * 80, y as u8 * 200, 7]);
        let png = png_rgb(&m).expect("png");
        let back = image::load_from_memory(&png).expect("decode").to_rgb8();
        assert_eq!(back.dimensions(), (3, 2));
        assert_eq!(back.get_pixel(2, 1).0, [160, 200, 7]);
        assert!(png_rgb(&Map2::<[u8; 3]>::filled(0, 0, [0; 3])).is_err());
    }

    #[test]
    fn colour_maps_invalid_to_black_and_the_range_ends_to_the_map_ends() {
        let m = Map2::from_vec(3, 1, vec![f32::NAN, 0.0, 1.0]).expect("map");
        let c = colour(&m, (0.0, 1.0), f32::is_finite);
        assert_eq!(*c.get(0, 0), [0, 0, 0]);
        assert_eq!(*c.get(1, 0), retrofit_io::depth::colormap(0.0));
        assert_eq!(*c.get(2, 0), retrofit_io::depth::colormap(1.0));
    }
}
