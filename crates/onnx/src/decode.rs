//! Decoding model outputs: VGGT's pose encoding, per-pixel entropy of head features, and the
//! uncertainty derived from confidence when a model exposes no features.

use crate::OnnxError;
use crate::preprocess::vggt_camera;
use rayon::prelude::*;
use retrofit_core::nalgebra::{Quaternion, UnitQuaternion};
use retrofit_core::{Camera, Rigid3, Vec3};

/// Decode one `pose_enc = [tx,ty,tz, qx,qy,qz,qw, fov_h, fov_w]` at model resolution `w × h`:
/// `cam_from_world = [R(q) | t]` (the quaternion is scalar-last and normalised here; VGGT's
/// `quat_to_mat` gives the same rotation for a non-unit quaternion) and the intrinsics of
/// [`vggt_camera`].
pub fn decode_pose_enc(enc: &[f32], w: usize, h: usize) -> Result<(Rigid3, Camera), OnnxError> {
    if enc.len() != 9 {
        return Err(OnnxError::Input(format!(
            "pose encoding has {} values, expected 9",
            enc.len()
        )));
    }
    let e: Vec<f64> = enc.iter().map(|&v| f64::from(v)).collect();
    if e.iter().any(|v| !v.is_finite()) {
        return Err(OnnxError::Degenerate(format!(
            "pose encoding {enc:?} is not finite"
        )));
    }
    let q = Quaternion::new(e[6], e[3], e[4], e[5]);
    let n = q.norm();
    if n < 1e-8 {
        return Err(OnnxError::Degenerate(format!(
            "pose encoding {enc:?} has a zero quaternion"
        )));
    }
    let rot = UnitQuaternion::new_unchecked(q / n);
    let pose = Rigid3::new(rot, Vec3::new(e[0], e[1], e[2]));
    let fov_ok = |f: f64| f > 1e-6 && f < std::f64::consts::PI - 1e-6;
    if !fov_ok(e[7]) || !fov_ok(e[8]) {
        return Err(OnnxError::Degenerate(format!(
            "predicted field of view (fov_h = {}, fov_w = {}) is outside (0, π)",
            e[7], e[8]
        )));
    }
    let cam = vggt_camera(e[7], e[8], w, h)?;
    Ok((pose, cam))
}

/// Pixels per parallel work item.
const BLOCK: usize = 2048;

/// `exp(x)` for `x <= 0` (as after subtracting the max), accurate to ~2 ulp, written so that
/// the loops over it vectorise (no libm call, no branches). Inputs below −87 give ~0.
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer
    let x = x.max(-87.0);
    // `t = n + MAGIC` holds the integer `n` in its low mantissa bits: read it with integer
    // ops (a float → int `as` cast saturates, which does not vectorise)
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let ni = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let r = x - n * LN2_HI - n * LN2_LO;
    // degree-6 Taylor polynomial on |r| <= ln2/2 (error < 2e-7 relative)
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let bits = (ni.wrapping_add(127) as u32) << 23;
    p * f32::from_bits(bits)
}

/// `ln(x)` for finite `x >= 1` (here `x = Σ exp(l − max) ∈ [1, C]`), branch-free so that it
/// vectorises; absolute error below 1e-6.
#[inline(always)]
fn ln_ge1(x: f32) -> f32 {
    const SQRT2: f32 = std::f32::consts::SQRT_2;
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    // centre the mantissa on 1: m in [√2/2, √2)
    let big = m > SQRT2;
    m = if big { m * 0.5 } else { m };
    e += i32::from(big);
    let t = (m - 1.0) / (m + 1.0); // |t| <= 0.1716
    let t2 = t * t;
    let p =
        2.0 * t * (1.0 + t2 * (1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (1.0 / 7.0 + t2 * (1.0 / 9.0)))));
    p + e as f32 * std::f32::consts::LN_2
}

/// Normalised softmax entropy per pixel of channel-major logits `feat = [C][n]` (as the model's
/// `[C, H, W]` feature block of one view), written to `out[n]`: `H(p) / log C` in [0, 1], the
/// same value as [`retrofit_core::prob::softmax_entropy`] at temperature 1 (a pixel with a
/// non-finite logit is computed by that function). Parallel over pixel blocks.
pub fn entropy_channel_major(
    feat: &[f32],
    channels: usize,
    out: &mut [f32],
) -> Result<(), OnnxError> {
    let n = out.len();
    if channels < 2 || feat.len() != channels * n {
        return Err(OnnxError::Input(format!(
            "features have {} values for {channels} channels × {n} pixels",
            feat.len()
        )));
    }
    let inv_log_c = 1.0 / (channels as f32).ln();
    const EXP_MASK: u32 = 0x7f80_0000;
    out.par_chunks_mut(BLOCK).enumerate().for_each(|(bi, o)| {
        let p0 = bi * BLOCK;
        let len = o.len();
        let mut max = [f32::NEG_INFINITY; BLOCK];
        let mut z = [0.0f32; BLOCK];
        let mut zl = [0.0f32; BLOCK];
        let (max, z, zl) = (&mut max[..len], &mut z[..len], &mut zl[..len]);
        // any non-finite logit in the block (an integer OR reduction, vectorised)
        let mut nonfinite = 0u32;
        for c in 0..channels {
            let l = &feat[c * n + p0..][..len];
            for (m, &v) in max.iter_mut().zip(l) {
                *m = m.max(v);
            }
            nonfinite |= l.iter().fold(0u32, |a, v| {
                a | u32::from(v.to_bits() & EXP_MASK == EXP_MASK)
            });
        }
        for c in 0..channels {
            let l = &feat[c * n + p0..][..len];
            for (((zi, zli), &m), &v) in z.iter_mut().zip(zl.iter_mut()).zip(max.iter()).zip(l) {
                let x = v - m;
                let e = exp_neg(x);
                *zi += e;
                *zli += e * x;
            }
        }
        for ((oi, &zi), &zli) in o.iter_mut().zip(z.iter()).zip(zl.iter()) {
            *oi = ((ln_ge1(zi) - zli / zi) * inv_log_c).clamp(0.0, 1.0);
        }
        if nonfinite != 0 {
            let mut logits = vec![0.0f32; channels];
            for (i, oi) in o.iter_mut().enumerate() {
                let p = p0 + i;
                for (c, l) in logits.iter_mut().enumerate() {
                    *l = feat[c * n + p];
                }
                if logits.iter().any(|v| !v.is_finite()) {
                    *oi = retrofit_core::prob::softmax_entropy(&logits, 1.0);
                }
            }
        }
    });
    Ok(())
}

/// The uncertainty used when a model has no logits output: `u = 1 / max(conf, 1)`, in (0, 1].
///
/// VGGT's confidences are `1 + exp(c) > 1`; `1/conf` maps the least confident prediction
/// (conf → 1) to 1 and a confident one (conf → ∞) to 0, monotonically. Non-finite confidence
/// gives 1 (fully uncertain).
#[inline]
pub fn uncertainty_from_confidence(conf: f32) -> f32 {
    if conf.is_finite() {
        1.0 / conf.max(1.0)
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn fast_exp_is_accurate() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 0.0 {
            let a = f64::from(exp_neg(x));
            let b = f64::from(x).exp();
            worst = worst.max(((a - b) / b).abs());
            x += 0.001;
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert!(exp_neg(-1000.0) < 1e-37);
    }

    #[test]
    fn fast_ln_is_accurate() {
        let mut x = 1.0f32;
        while x < 1000.0 {
            assert!(
                (f64::from(ln_ge1(x)) - f64::from(x).ln()).abs() < 1e-6,
                "{x}"
            );
            x *= 1.0007;
        }
    }

    #[test]
    fn entropy_matches_core_oracle() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(c, n, spread) in &[
            (2usize, 5000usize, 1.0f32),
            (8, 3000, 10.0),
            (32, 4100, 4.0),
            (32, 100, 60.0),
        ] {
            let mut feat: Vec<f32> = (0..c * n)
                .map(|_| rng.random_range(-spread..spread))
                .collect();
            // a few non-finite logits and an all-equal pixel
            feat[7] = f32::NEG_INFINITY;
            feat[n + 9] = f32::NAN;
            for ch in 0..c {
                feat[ch * n + 11] = 0.25;
            }
            let mut out = vec![0.0f32; n];
            entropy_channel_major(&feat, c, &mut out).expect("entropy");
            for p in 0..n {
                let logits: Vec<f32> = (0..c).map(|ch| feat[ch * n + p]).collect();
                let want = retrofit_core::prob::softmax_entropy(&logits, 1.0);
                assert!(
                    (out[p] - want).abs() < 2e-5,
                    "c={c} p={p}: {} vs {want}",
                    out[p]
                );
            }
            assert!((out[11] - 1.0).abs() < 1e-6);
        }
        assert!(entropy_channel_major(&[0.0; 10], 3, &mut [0.0; 3]).is_err());
        assert!(entropy_channel_major(&[0.0; 3], 1, &mut [0.0; 3]).is_err());
    }

    #[test]
    fn pose_decoding() {
        // rotation of 0.7 rad about y, quaternion scaled by 3 (not unit), scalar last
        let (s, c) = (0.35f64.sin(), 0.35f64.cos());
        let enc = [
            0.1f32,
            -0.2,
            0.3,
            0.0,
            (3.0 * s) as f32,
            0.0,
            (3.0 * c) as f32,
            0.9,
            1.2,
        ];
        let (pose, cam) = decode_pose_enc(&enc, 42, 28).expect("decode");
        let r = pose.rotation_matrix();
        assert!((r[(0, 0)] - 0.7f64.cos()).abs() < 1e-6);
        assert!((r[(0, 2)] - 0.7f64.sin()).abs() < 1e-6);
        assert!((r[(2, 0)] + 0.7f64.sin()).abs() < 1e-6);
        assert!((pose.translation - Vec3::new(0.1, -0.2, 0.3)).norm() < 1e-6);
        assert!((cam.fy - 14.0 / 0.45f64.tan()).abs() < 1e-4);
        assert!((cam.cx - 21.5).abs() < 1e-12 && (cam.cy - 14.5).abs() < 1e-12);
        let mut bad = enc;
        bad[3..7].copy_from_slice(&[0.0; 4]);
        assert!(decode_pose_enc(&bad, 42, 28).is_err());
        let mut bad = enc;
        bad[7] = -0.1;
        assert!(decode_pose_enc(&bad, 42, 28).is_err());
        let mut bad = enc;
        bad[0] = f32::NAN;
        assert!(decode_pose_enc(&bad, 42, 28).is_err());
        assert!(decode_pose_enc(&enc[..8], 42, 28).is_err());
    }

    #[test]
    fn confidence_mapping() {
        assert_eq!(uncertainty_from_confidence(1.0), 1.0);
        assert_eq!(uncertainty_from_confidence(4.0), 0.25);
        assert_eq!(uncertainty_from_confidence(0.5), 1.0);
        assert_eq!(uncertainty_from_confidence(f32::NAN), 1.0);
        assert!(uncertainty_from_confidence(1e6) < 1e-5);
    }
}
