//! Procedural, band-limited textures evaluated at world points (so they are view consistent).

use retrofit_core::Vec3;

/// The pattern of a material.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// Multi-octave value noise only.
    Noise,
    /// A 3D checker of cell size `cell` metres, mixed with noise.
    Checker { cell: f64 },
    /// Bands along one world axis (0, 1, 2) with period `period` metres, mixed with noise.
    Stripes { period: f64, axis: usize },
}

/// A procedural Lambertian material: the albedo blends `dark` and `light` by a pattern value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub dark: [f32; 3],
    pub light: [f32; 3],
    pub pattern: Pattern,
    /// Longest noise wavelength (metres); octaves halve it down to [`MIN_WAVELENGTH`].
    pub max_wavelength: f64,
    pub seed: u32,
}

/// The finest noise wavelength (metres): about 2 px at 2048 px wide, 4 m away.
pub const MIN_WAVELENGTH: f64 = 0.003;

/// A 32-bit integer hash (murmur3's finaliser over a combination of the inputs).
#[inline]
pub(crate) fn hash4(a: u32, b: u32, c: u32, d: u32) -> u32 {
    let mut h = a
        .wrapping_mul(0x9E37_79B1)
        .wrapping_add(b.wrapping_mul(0x85EB_CA77))
        .wrapping_add(c.wrapping_mul(0xC2B2_AE3D))
        .wrapping_add(d.wrapping_mul(0x27D4_EB2F));
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h = h.wrapping_mul(0xC2B2_AE35);
    h ^= h >> 16;
    h
}

/// A hash mapped to [0, 1).
#[inline]
pub(crate) fn hash_unit(a: u32, b: u32, c: u32, d: u32) -> f64 {
    f64::from(hash4(a, b, c, d) >> 8) / f64::from(1u32 << 24)
}

#[inline]
fn lattice(ix: i64, iy: i64, iz: i64, seed: u32) -> f64 {
    2.0 * hash_unit(ix as u32, iy as u32, iz as u32, seed) - 1.0
}

#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Trilinear value noise in [-1, 1] with a quintic fade, unit lattice.
fn value_noise(p: Vec3, seed: u32) -> f64 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (u, v, w) = (fade(p.x - fx), fade(p.y - fy), fade(p.z - fz));
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let c = |dx, dy, dz| lattice(ix + dx, iy + dy, iz + dz, seed);
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), u);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), u);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), u);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), u);
    lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)
}

/// How much of a feature of wavelength `lambda` survives a footprint of `fp` metres: 1 when it
/// spans at least 4 footprints, 0 below 2 (a smooth ramp between).
#[inline]
fn band_weight(lambda: f64, fp: f64) -> f64 {
    if fp <= 0.0 {
        return 1.0;
    }
    let x = (lambda / (2.0 * fp) - 1.0).clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Band-limited fractal noise, roughly in [-1, 1]: octaves whose wavelength is below about two
/// footprints `fp` (metres per sample on the surface) are faded out, which is what anti-aliases
/// the texture inside smooth regions.
pub(crate) fn fbm(p: Vec3, max_wavelength: f64, seed: u32, fp: f64) -> f64 {
    let mut lambda = max_wavelength;
    let (mut sum, mut norm) = (0.0, 0.0);
    let mut k = 0u32;
    while lambda >= MIN_WAVELENGTH * 0.999 {
        let amp = (lambda / max_wavelength).powf(0.3);
        norm += amp;
        let w = band_weight(lambda, fp);
        if w > 0.0 {
            // a per-octave offset decorrelates the lattices
            let off = Vec3::new(
                hash_unit(k, seed, 1, 7) * 97.0,
                hash_unit(k, seed, 2, 7) * 97.0,
                hash_unit(k, seed, 3, 7) * 97.0,
            );
            sum += w * amp * value_noise(p / lambda + off, seed.wrapping_add(k.wrapping_mul(7919)));
        }
        lambda *= 0.5;
        k += 1;
    }
    // value noise has a standard deviation of about 0.3; scale so the sum spans about [-1, 1]
    if norm > 0.0 {
        (sum / norm * 2.2).clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

impl Material {
    /// The albedo at world point `p` for a sampling footprint of `fp` metres.
    pub fn albedo(&self, p: Vec3, fp: f64) -> [f32; 3] {
        let n = fbm(p, self.max_wavelength, self.seed, fp);
        let pattern = match self.pattern {
            Pattern::Noise => 0.0,
            Pattern::Checker { cell } => {
                let q = p / cell;
                let parity =
                    (q.x.floor() as i64 + q.y.floor() as i64 + q.z.floor() as i64).rem_euclid(2);
                let s = if parity == 0 { 1.0 } else { -1.0 };
                s * band_weight(2.0 * cell, fp)
            }
            Pattern::Stripes { period, axis } => {
                let x = p[axis.min(2)] / period;
                (std::f64::consts::TAU * x).sin() * band_weight(period, fp)
            }
        };
        let t = match self.pattern {
            Pattern::Noise => 0.5 + 0.5 * n,
            _ => 0.5 + 0.25 * pattern + 0.3 * n,
        }
        .clamp(0.0, 1.0) as f32;
        [
            self.dark[0] + (self.light[0] - self.dark[0]) * t,
            self.dark[1] + (self.light[1] - self.dark[1]) * t,
            self.dark[2] + (self.light[2] - self.dark[2]) * t,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_varies_at_fine_scales() {
        let mut fine = Vec::new();
        for i in 0..2000 {
            let p = Vec3::new(0.3 + i as f64 * 0.001, 1.1, -0.2);
            let a = fbm(p, 0.5, 3, 0.0);
            assert_eq!(a, fbm(p, 0.5, 3, 0.0));
            assert!((-1.0..=1.0).contains(&a));
            fine.push(a);
        }
        // neighbouring millimetres differ: there is texture at the pixel scale of a 2K image
        let mean_step: f64 = fine.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / 1999.0;
        assert!(mean_step > 0.01, "mean 1 mm step {mean_step}");
        // and the total contrast is large
        let (lo, hi) = fine
            .iter()
            .fold((1.0f64, -1.0f64), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(hi - lo > 0.8, "range {lo}..{hi}");
        // a large footprint removes the fine octaves: the 1 mm steps become much smaller
        let blurred: Vec<f64> = (0..2000)
            .map(|i| fbm(Vec3::new(0.3 + i as f64 * 0.001, 1.1, -0.2), 0.5, 3, 0.02))
            .collect();
        let blurred_step: f64 =
            blurred.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / 1999.0;
        assert!(
            blurred_step < 0.5 * mean_step,
            "{blurred_step} vs {mean_step}"
        );
    }
}
