//! Gated fusion: the fusion modes and training the gate on seeded synthetic samples.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_select::*;

/// Half the samples have an accurate, confident refinement of a 3 %-noisy coarse value; the
/// other half a confident, accurate coarse value and a refinement that is noise (±30 %) with a
/// high entropy. Depths span 1–50 m so that the gate must be scale-free.
fn samples(n: usize, seed: u64) -> Vec<(GateSample, bool)> {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let gt = 50f32.powf(r.random_range(0.0f32..1.0));
            let refined_good = r.random_range(0.0f32..1.0) < 0.5;
            let s = if refined_good {
                GateSample {
                    coarse: gt * (1.0 + normal(&mut r, 0.03)),
                    refined: gt * (1.0 + normal(&mut r, 0.001)),
                    h_coarse: r.random_range(0.3f32..1.0),
                    h_refined: r.random_range(0.0f32..0.4),
                    gt,
                }
            } else {
                GateSample {
                    coarse: gt * (1.0 + normal(&mut r, 0.003)),
                    refined: gt * (1.0 + r.random_range(-0.3f32..0.3)),
                    h_coarse: r.random_range(0.0f32..0.5),
                    h_refined: r.random_range(0.5f32..1.0),
                    gt,
                }
            };
            (s, refined_good)
        })
        .collect()
}

/// Box–Muller normal draw.
fn normal(r: &mut ChaCha8Rng, sd: f32) -> f32 {
    let u1 = r.random_range(1e-7f32..1.0);
    let u2 = r.random_range(0.0f32..1.0);
    sd * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn mean_rel_error(s: &[(GateSample, bool)], fuse: impl Fn(&GateSample) -> f32) -> f64 {
    s.iter()
        .map(|(x, _)| f64::from((fuse(x) - x.gt).abs() / x.gt))
        .sum::<f64>()
        / s.len() as f64
}

#[test]
fn fit_gate_picks_the_right_source_and_beats_direct_and_a_constant_weight() {
    let train = samples(4000, 1);
    let test = samples(2000, 2);
    let opts = TrainOptions {
        seed: 3,
        epochs: 150,
        lr: 0.01,
        hidden: 8,
        batch_size: 256,
        l2: 1e-5,
    };
    let only: Vec<GateSample> = train.iter().map(|s| s.0).collect();
    let gate = fit_gate(&only, &opts).expect("fit");
    // where the refinement is right the coarse weight is small, where it is noise large
    let mean_w = |good: bool| {
        let v: Vec<f32> = test
            .iter()
            .filter(|s| s.1 == good)
            .map(|(s, _)| gate.weight(s.pixel()))
            .collect();
        v.iter().sum::<f32>() / v.len() as f32
    };
    let (w_good, w_noise) = (mean_w(true), mean_w(false));
    assert!(
        w_good < 0.15,
        "coarse weight where the refinement is right: {w_good}"
    );
    assert!(
        w_noise > 0.85,
        "coarse weight where the refinement is noise: {w_noise}"
    );

    let gated = mean_rel_error(&test, |s| gate.fuse(FusionMode::Gated, s.pixel()));
    let direct = mean_rel_error(&test, |s| gate.fuse(FusionMode::Direct, s.pixel()));
    // the best constant weight, chosen on the training set
    let best_c = (0..=100)
        .map(|k| k as f32 / 100.0)
        .min_by(|&a, &b| {
            let e = |w: f32| mean_rel_error(&train, |s| w * s.coarse + (1.0 - w) * s.refined);
            e(a).total_cmp(&e(b))
        })
        .expect("grid");
    let constant = mean_rel_error(&test, |s| best_c * s.coarse + (1.0 - best_c) * s.refined);
    let coarse = mean_rel_error(&test, |s| s.coarse);
    eprintln!(
        "gate: w_good {w_good:.3}, w_noise {w_noise:.3}; mean rel error gated {gated:.5}, direct {direct:.5}, constant({best_c}) {constant:.5}, coarse {coarse:.5}"
    );
    assert!(
        gated < 0.5 * direct && gated < 0.5 * constant && gated < 0.5 * coarse,
        "gated {gated}, direct {direct}, constant({best_c}) {constant}, coarse {coarse}"
    );
    // deterministic given the seed
    assert_eq!(fit_gate(&only, &opts).expect("fit"), gate);
    // JSON round trip of trained weights
    let back: Gate = load_weights_json(&save_weights_json(&gate).expect("save")).expect("load");
    assert_eq!(back, gate);
}

#[test]
fn fit_gate_rejects_bad_input() {
    let bad = GateSample {
        coarse: -1.0,
        refined: 1.0,
        h_coarse: 0.0,
        h_refined: 0.0,
        gt: 1.0,
    };
    assert!(fit_gate(&[bad, bad], &TrainOptions::default()).is_err());
    let ok = GateSample {
        coarse: 1.0,
        refined: 1.1,
        h_coarse: 0.0,
        h_refined: 0.0,
        gt: 1.0,
    };
    assert!(
        fit_gate(
            &[ok, ok],
            &TrainOptions {
                hidden: 0,
                ..Default::default()
            }
        )
        .is_err()
    );
    assert!(
        fit_gate(
            &[ok, ok],
            &TrainOptions {
                lr: f32::NAN,
                ..Default::default()
            }
        )
        .is_err()
    );
}

#[test]
fn fusion_modes() {
    let g = Gate::default_weights();
    assert!(g.validate().is_ok());
    // Direct replaces
    assert_eq!(
        g.fuse(FusionMode::Direct, GatePixel::new(2.0, 2.2, 0.1, 0.9)),
        2.2
    );
    // Entropy: w = H(ΔY) / (H(Ŷ) + H(ΔY))
    let e = g.fuse(FusionMode::Entropy, GatePixel::new(2.0, 3.0, 0.2, 0.6));
    assert!((e - (0.75 * 2.0 + 0.25 * 3.0)).abs() < 1e-6, "{e}");
    assert!((g.fuse(FusionMode::Entropy, GatePixel::new(2.0, 3.0, 0.0, 0.0)) - 2.5).abs() < 1e-6);
    // Gated is a convex combination and scale-free
    for (c, r, hc, hr) in [
        (2.0f32, 2.1f32, 0.1f32, 0.8f32),
        (5.0, 4.0, 0.9, 0.1),
        (1.0, 1.0, 0.5, 0.5),
    ] {
        let y = g.fuse(FusionMode::Gated, GatePixel::new(c, r, hc, hr));
        assert!(y >= c.min(r) - 1e-6 && y <= c.max(r) + 1e-6);
        let w = g.weight(GatePixel::new(c, r, hc, hr));
        let w100 = g.weight(GatePixel::new(100.0 * c, 100.0 * r, hc, hr));
        assert!((w - w100).abs() < 1e-5);
    }
    // the hand-set gate favours the less uncertain value; the trained (committed) one gives
    // the coarse depth less weight when it is the more uncertain of the two
    let h = Gate::hand_set();
    assert!(h.weight(GatePixel::new(2.0, 2.1, 0.9, 0.1)) < 0.5);
    assert!(h.weight(GatePixel::new(2.0, 2.1, 0.1, 0.9)) > 0.5);
    let (w_unsure, w_sure) = (
        g.weight(GatePixel::new(2.0, 2.1, 0.9, 0.1)),
        g.weight(GatePixel::new(2.0, 2.1, 0.1, 0.9)),
    );
    assert!(w_unsure < w_sure, "{w_unsure} vs {w_sure}");
    // invalid values: keep the valid one
    for mode in [FusionMode::Direct, FusionMode::Entropy, FusionMode::Gated] {
        assert_eq!(g.fuse(mode, GatePixel::new(2.0, f32::NAN, 0.1, 0.1)), 2.0);
        assert_eq!(g.fuse(mode, GatePixel::new(2.0, 0.0, 0.1, 0.1)), 2.0);
        assert_eq!(g.fuse(mode, GatePixel::new(f32::NAN, 3.0, 0.1, 0.1)), 3.0);
        assert!(
            g.fuse(mode, GatePixel::new(f32::NAN, f32::NAN, 0.1, 0.1))
                .is_nan()
        );
    }
    assert_eq!(
        "gated".parse::<FusionMode>().expect("parse"),
        FusionMode::Gated
    );
    assert_eq!(FusionMode::Entropy.to_string(), "entropy");
    assert!("mean".parse::<FusionMode>().is_err());
}

#[test]
fn committed_gate_json_parses_and_round_trips() {
    let json = include_str!("../weights/gate.json");
    let g: Gate = load_weights_json(json).expect("weights/gate.json");
    assert_eq!(g, Gate::default_weights());
    let back: Gate = load_weights_json(&save_weights_json(&g).expect("save")).expect("load");
    assert_eq!(back, g);
    let mut broken = g.clone();
    broken.w2.pop();
    assert!(save_weights_json(&broken).is_err());
    assert!(load_weights_json::<Gate>(&json.replace("gate/v1", "gate/v0")).is_err());
}
