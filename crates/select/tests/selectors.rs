//! Selectors, calibration, the learned selector and the metrics, on constructed data with known
//! answers.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use retrofit_core::{BackboneView, Camera, Map2, Rigid3, UncertaintySource};
use retrofit_select::*;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A view with the given depth and entropy and every extra.
fn view(depth: Map2<f32>, entropy: Map2<f32>, extras: Vec<(String, Map2<f32>)>) -> BackboneView {
    let (w, h) = (depth.width(), depth.height());
    BackboneView {
        index: 0,
        points: Map2::filled(w, h, [f32::NAN; 3]),
        confidence: entropy.map(|e| 1.0 - e),
        entropy,
        uncertainty_source: UncertaintySource::LogitEntropy { channels: 64 },
        camera: Camera::pinhole(
            1,
            w as u32,
            h as u32,
            50.0,
            50.0,
            w as f64 / 2.0,
            h as f64 / 2.0,
        ),
        cam_from_world: Rigid3::identity(),
        extras,
        depth,
    }
}

/// Features with only the given maps present.
fn features(w: usize, h: usize, maps: &[(Feature, Map2<f32>)]) -> PixelFeatures {
    let mut all: [Option<Map2<f32>>; NUM_FEATURES] = Default::default();
    for (f, m) in maps {
        all[f.index()] = Some(m.clone());
    }
    PixelFeatures::from_maps(w, h, all).expect("sizes")
}

fn selector(kind: SelectorKind, fraction: Option<f64>, alpha: Option<f32>, seed: u64) -> Selector {
    Selector::new(SelectOptions {
        kind,
        fraction,
        alpha,
        seed,
    })
    .expect("selector")
}

/// A random, piecewise-smooth depth map with steps (so that its gradient varies a lot).
fn random_depth(w: usize, h: usize, seed: u64) -> Map2<f32> {
    let mut r = rng(seed);
    let noise: Vec<f32> = (0..w * h).map(|_| r.random_range(0.0f32..0.05)).collect();
    Map2::from_fn(w, h, |c, row| {
        let step = if (c / 16 + row / 11) % 2 == 0 {
            1.0
        } else {
            1.6
        };
        step * (3.0 + 0.01 * c as f32) * (1.0 + noise[row * w + c])
    })
}

#[test]
fn edge_recall_is_one_when_the_error_is_a_monotone_function_of_the_depth_gradient() {
    let (w, h) = (96, 64);
    let depth = random_depth(w, h, 1);
    let mut r = rng(2);
    let entropy = Map2::from_fn(w, h, |_, _| r.random_range(0.0f32..1.0));
    let v = view(depth.clone(), entropy, vec![]);
    let f = compute_features(&v, &Map2::filled(w, h, 0.5), None);
    let g = f.get(Feature::DepthGradient).expect("gradient");
    // every pixel has a finite depth and the gradients are distinct enough
    let error = g.map(|&x| 0.002 + x * x);
    let edge = selector(SelectorKind::Edge, Some(0.1), None, 0).score(&f);
    assert_eq!(selector_recall(&edge, &error, 0.1).expect("recall"), 1.0);
    // the curve is monotone and reaches 1 at every fraction ≥ 10 %
    let curve = recall_curve(&edge, &error, &[0.0, 0.05, 0.1, 0.2, 0.5, 1.0]).expect("curve");
    assert_eq!(curve[0], 0.0);
    assert!((curve[1] - 0.5).abs() < 0.01, "{curve:?}");
    assert_eq!(&curve[2..], &[1.0, 1.0, 1.0, 1.0]);
    // the (random) entropy does not find these pixels
    let ent = selector(SelectorKind::Entropy, Some(0.1), None, 0).score(&f);
    let re = selector_recall(&ent, &error, 0.1).expect("recall");
    assert!(re < 0.2, "entropy recall {re}");
}

#[test]
fn random_recall_is_about_the_fraction_and_seeded() {
    let (w, h) = (120, 100);
    let mut r = rng(3);
    let error = Map2::from_fn(w, h, |_, _| r.random_range(0.0f32..1.0));
    let f = features(w, h, &[(Feature::Entropy, Map2::filled(w, h, 0.5))]);
    for (seed, frac) in [(1u64, 0.1), (2, 0.2), (3, 0.3)] {
        let s = selector(SelectorKind::Random, Some(frac), None, seed).score(&f);
        assert!(s.as_slice().iter().all(|v| (0.0..1.0).contains(v)));
        let rec = selector_recall(&s, &error, frac).expect("recall");
        // hypergeometric sd ≈ 0.013 at 1200 high-error pixels: 4 sd
        assert!(
            (rec - frac).abs() < 0.055,
            "seed {seed}: recall {rec} at {frac}"
        );
    }
    // seeded: same seed, same scores and selection; another seed, others
    let a = selector(SelectorKind::Random, Some(0.1), None, 9);
    let b = selector(SelectorKind::Random, Some(0.1), None, 9);
    let c = selector(SelectorKind::Random, Some(0.1), None, 10);
    assert_eq!(a.score(&f), b.score(&f));
    assert_ne!(a.score(&f), c.score(&f));
    let full = Map2::filled(400, 300, 0.5f32);
    let (sa, sc) = (a.select(&full), c.select(&full));
    assert_eq!(sa, b.select(&full));
    assert_ne!(sa, sc);
    assert_eq!(sa.len(), 12_000);
    // random over full-res pixels: independent of the score and spread over the image
    let top_half = sa.iter().filter(|p| p.1 < 150).count();
    assert!(
        (top_half as f64 / 12_000.0 - 0.5).abs() < 0.03,
        "{top_half}"
    );
    // with alpha: each pixel with probability 1 − α
    let ra = selector(SelectorKind::Random, None, Some(0.75), 4).select(&full);
    assert!((fraction_selected(ra.len(), 400, 300) - 0.25).abs() < 0.01);
}

#[test]
fn top_k_selects_exactly_round_k_n_pixels_in_score_order() {
    let (w, h) = (37, 23); // N = 851
    let mut r = rng(4);
    // few distinct values so that there are many ties, plus NaNs
    let score = Map2::from_fn(w, h, |_, _| {
        let v = (r.random_range(0..20u32) as f32) / 20.0;
        if v == 0.95 { f32::NAN } else { v }
    });
    for frac in [0.0, 0.01, 0.15, 0.5, 0.999, 1.0] {
        let sel = selector(SelectorKind::Entropy, Some(frac), None, 0).select(&score);
        let k = (frac * 851.0f64).round() as usize;
        assert_eq!(sel.len(), k, "fraction {frac}");
        // brute-force oracle: sort by (score descending, NaN last, index ascending)
        let mut order: Vec<usize> = (0..w * h).collect();
        let key = |i: usize| {
            let v = score.as_slice()[i];
            if v.is_nan() { f32::NEG_INFINITY } else { v }
        };
        order.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
        let mut want: Vec<usize> = order[..k].to_vec();
        want.sort_unstable();
        let got: Vec<usize> = sel
            .iter()
            .map(|&(c, r)| r as usize * w + c as usize)
            .collect();
        assert_eq!(got, want, "fraction {frac}");
        // row-major order
        assert!(sel.windows(2).all(|p| (p[0].1, p[0].0) < (p[1].1, p[1].0)));
    }
    // All: every pixel
    let all = selector(SelectorKind::All, Some(0.1), None, 0).select(&score);
    assert_eq!(all.len(), w * h);
    assert_eq!(all[w + 2], (2, 1));
    assert_eq!(fraction_selected(all.len(), w, h), 1.0);
    // upsampled selection counts full-res pixels
    let up =
        selector(SelectorKind::Entropy, Some(0.15), None, 0).select_upsampled(&score, 3 * w, 3 * h);
    assert_eq!(up.len(), (0.15f64 * (9 * w * h) as f64).round() as usize);
}

#[test]
fn alpha_thresholds_the_calibrated_probability_whatever_the_temperature() {
    // latent P(error > 1 %) = u; two "temperatures" give entropies h = u^0.5 and h = u^3
    let n = 30_000;
    let mut r = rng(5);
    let us: Vec<f32> = (0..n).map(|_| r.random_range(0.0f32..1.0)).collect();
    let wrong: Vec<bool> = us
        .iter()
        .map(|&u| r.random_range(0.0f32..1.0) < u)
        .collect();
    let (w, h) = (100, 100);
    let test_u = Map2::from_fn(w, h, |_, _| r.random_range(0.0f32..1.0));
    for gamma in [0.5f32, 3.0] {
        let samples: Vec<SelectorSample> = us
            .iter()
            .zip(&wrong)
            .map(|(&u, &bad)| {
                let mut features = [f32::NAN; NUM_FEATURES];
                features[Feature::Entropy.index()] = u.powf(gamma);
                SelectorSample {
                    features,
                    coarse_rel_error: if bad { 0.05 } else { 0.001 },
                }
            })
            .collect();
        let model = fit_selector(&samples, &TrainOptions::default()).expect("fit");
        let sel = Selector::with_model(
            SelectOptions {
                kind: SelectorKind::Entropy,
                fraction: None,
                alpha: Some(0.3),
                seed: 0,
            },
            model,
        )
        .expect("selector");
        let entropy = test_u.map(|u| u.powf(gamma));
        let f = features(w, h, &[(Feature::Entropy, entropy.clone())]);
        let score = sel.score(&f);
        assert!(score.as_slice().iter().all(|v| (0.0..=1.0).contains(v)));
        let picked = sel.select(&score);
        let share = fraction_selected(picked.len(), w, h);
        assert!((share - 0.7).abs() < 0.03, "γ = {gamma}: selected {share}");
        let low = picked
            .iter()
            .filter(|&&(c, r)| *test_u.get(c as usize, r as usize) < 0.25)
            .count();
        assert!(
            (low as f64) < 0.02 * picked.len() as f64,
            "γ = {gamma}: {low} picked with u < 0.25"
        );
        // whereas the raw entropy at 0.3 would select u > 0.3^(1/γ): 91 % or 33 % of the pixels
        let raw = entropy.as_slice().iter().filter(|&&e| e > 0.3).count() as f64 / (w * h) as f64;
        assert!((raw - (1.0 - 0.3f64.powf(1.0 / f64::from(gamma)))).abs() < 0.03);
    }
}

#[test]
fn logistic_fit_recovers_a_known_weight_vector() {
    // logit = 1 + 4·entropy − 3·mixture + 2·confidence (best cost irrelevant); U(0,1) features
    let truth = [
        (Feature::Entropy, 4.0f64),
        (Feature::MixtureEntropy, -3.0),
        (Feature::BestCost, 0.0),
        (Feature::Confidence, 2.0),
    ];
    let mut r = rng(6);
    let draw = |r: &mut ChaCha8Rng, noisy: bool| -> SelectorSample {
        let mut features = [f32::NAN; NUM_FEATURES];
        let mut logit = 1.0 - 2.5; // centred so the classes are balanced
        for (f, a) in truth {
            let x = r.random_range(0.0f32..1.0);
            features[f.index()] = x;
            logit += a * f64::from(x);
        }
        let p = 1.0 / (1.0 + (-logit).exp());
        let bad = if noisy {
            f64::from(r.random_range(0.0f32..1.0)) < p
        } else {
            logit > 0.0
        };
        SelectorSample {
            features,
            coarse_rel_error: if bad { 0.02 } else { 0.002 },
        }
    };
    let raw_coeffs = |m: &LearnedModel| -> Vec<f64> {
        truth
            .iter()
            .map(|(f, _)| {
                f64::from(m.logistic.weights[f.index()]) / f64::from(m.logistic.std[f.index()])
            })
            .collect()
    };
    // Bernoulli labels: the MLE is the true vector
    let noisy: Vec<SelectorSample> = (0..20_000).map(|_| draw(&mut r, true)).collect();
    let m = fit_selector(
        &noisy,
        &TrainOptions {
            l2: 0.0,
            ..Default::default()
        },
    )
    .expect("fit");
    let got = raw_coeffs(&m);
    eprintln!("logistic: recovered {got:?}");
    for ((f, want), g) in truth.iter().zip(&got) {
        assert!((g - want).abs() < 0.3, "{f:?}: {g} vs {want}");
    }
    let lg = &m.logistic;
    let intercept = f64::from(lg.bias)
        - truth
            .iter()
            .map(|(f, _)| {
                f64::from(lg.weights[f.index()]) * f64::from(lg.mean[f.index()])
                    / f64::from(lg.std[f.index()])
            })
            .sum::<f64>();
    assert!((intercept - (-1.5)).abs() < 0.3, "intercept {intercept}");
    // absent features get weight 0
    assert_eq!(lg.weights[Feature::DepthGradient.index()], 0.0);
    // separable labels: the direction is recovered
    let sep: Vec<SelectorSample> = (0..5_000).map(|_| draw(&mut r, false)).collect();
    let ms = fit_selector(&sep, &TrainOptions::default()).expect("fit");
    let g = raw_coeffs(&ms);
    let want: Vec<f64> = truth.iter().map(|t| t.1).collect();
    let dot: f64 = g.iter().zip(&want).map(|(a, b)| a * b).sum();
    let cos = dot
        / (g.iter().map(|v| v * v).sum::<f64>().sqrt()
            * want.iter().map(|v| v * v).sum::<f64>().sqrt());
    assert!(cos > 0.98, "cosine {cos}: {g:?}");
    // deterministic
    assert_eq!(
        fit_selector(&sep, &TrainOptions::default()).expect("fit"),
        ms
    );
    assert!(fit_selector(&[], &TrainOptions::default()).is_err());
}

#[test]
fn learned_selector_combines_features_that_each_catch_half_the_errors() {
    // errors come from two causes: depth edges and cross-view inconsistency; each raw selector
    // sees one cause, the learned one both
    let (w, h) = (80, 60);
    let make = |seed: u64| {
        let mut r = rng(seed);
        // vertical depth steps every 20 columns (7.5 % of the pixels are next to one)
        let depth = Map2::from_fn(w, h, |c, _| {
            let step = if (c / 20) % 2 == 0 { 1.0 } else { 1.6 };
            step * (3.0 + 0.01 * c as f32) * (1.0 + r.random_range(0.0f32..0.05))
        });
        let grad = retrofit_select::depth_gradient(&depth);
        // 6 % of the pixels disagree with the other views
        let cons = Map2::from_fn(w, h, |_, _| {
            if r.random_range(0.0f32..1.0) < 0.06 {
                r.random_range(0.1f32..0.3)
            } else {
                r.random_range(0.0f32..0.003)
            }
        });
        let entropy = Map2::from_fn(w, h, |_, _| r.random_range(0.0f32..1.0));
        let error = Map2::from_fn(w, h, |c, row| {
            let g = *grad.get(c, row);
            0.001 + 0.5 * g * g + 0.5 * *cons.get(c, row)
        });
        let v = view(depth, entropy, vec![]);
        (
            compute_features(&v, &Map2::filled(w, h, 0.5), Some(&cons)),
            error,
        )
    };
    let mut samples = Vec::new();
    for seed in 0..3 {
        let (f, e) = make(seed);
        for i in 0..f.len() {
            samples.push(SelectorSample {
                features: f.at_index(i),
                coarse_rel_error: e.as_slice()[i],
            });
        }
    }
    let model = fit_selector(&samples, &TrainOptions::default()).expect("fit");
    let (f, e) = make(42);
    let rec = |kind| {
        let s = Selector::with_model(
            SelectOptions {
                kind,
                ..Default::default()
            },
            model.clone(),
        )
        .expect("sel");
        selector_recall(&s.score(&f), &e, 0.15).expect("recall")
    };
    let (learned, edge, entropy) = (
        rec(SelectorKind::Learned),
        rec(SelectorKind::Edge),
        rec(SelectorKind::Entropy),
    );
    eprintln!("recall at 15 %: learned {learned:.3}, edge {edge:.3}, entropy {entropy:.3}");
    assert!(
        learned > 0.9 && learned > edge + 0.2,
        "learned {learned}, edge {edge}"
    );
    assert!(entropy < 0.3, "entropy {entropy}");
}

#[test]
fn compute_features_reads_the_view_and_resamples_mismatched_inputs() {
    let (w, h) = (8, 6);
    let depth = Map2::from_fn(w, h, |c, _| if c < 4 { 2.0f32 } else { 4.0 });
    let entropy = Map2::from_fn(w, h, |c, r| (c + r) as f32 / 20.0);
    let extras = vec![
        ("mixture_entropy".to_string(), Map2::filled(w, h, 0.25f32)),
        ("peak_ratio".to_string(), Map2::filled(w / 2, h / 2, 3.0f32)), // half size: resampled
        ("best_cost".to_string(), Map2::filled(w, h, 0.5f32)),
        ("depth_index".to_string(), Map2::filled(w, h, 7.0f32)),
    ];
    let v = view(depth, entropy.clone(), extras);
    let gray = Map2::from_fn(w, h, |c, _| 0.1 * c as f32);
    let f = compute_features(&v, &gray, None);
    assert_eq!(f.size(), (w, h));
    assert_eq!(f.get(Feature::Entropy), Some(&entropy));
    let x = f.at(3, 2);
    assert_eq!(x[Feature::MixtureEntropy.index()], 0.25);
    assert!((x[Feature::DepthGradient.index()] - std::f32::consts::LN_2).abs() < 1e-6);
    assert_eq!(x[Feature::PeakRatio.index()], 3.0);
    assert_eq!(x[Feature::BestCost.index()], 0.5);
    assert!((x[Feature::ImageGradient.index()] - 0.1).abs() < 1e-6);
    assert!(x[Feature::Consistency.index()].is_nan());
    assert!(!f.has(Feature::Consistency));
    assert!((x[Feature::Confidence.index()] - (1.0 - 5.0 / 20.0)).abs() < 1e-6);
    // without a gray image the image gradient is absent; without the extra the mixture
    // selector falls back to the entropy
    let v2 = view(v.depth.clone(), entropy.clone(), vec![]);
    let f2 = compute_features(
        &v2,
        &Map2::filled(0, 0, 0.0),
        Some(&Map2::filled(w, h, 0.1)),
    );
    assert!(!f2.has(Feature::ImageGradient));
    assert!(f2.has(Feature::Consistency));
    let me = selector(SelectorKind::MixtureEntropy, Some(0.1), None, 0).score(&f2);
    let en = selector(SelectorKind::Entropy, Some(0.1), None, 0).score(&f2);
    assert_eq!(me, en);
    // an invalid coarse depth scores 0 for Edge
    let mut d3 = v.depth.clone();
    *d3.get_mut(0, 0) = f32::NAN;
    let f3 = compute_features(&view(d3, entropy, vec![]), &gray, None);
    assert_eq!(
        *selector(SelectorKind::Edge, Some(0.1), None, 0)
            .score(&f3)
            .get(0, 0),
        0.0
    );
}

#[test]
fn default_selector_weights_load_and_round_trip_through_json() {
    let m = LearnedModel::default_weights().expect("committed selector.json");
    let json = save_weights_json(&m).expect("save");
    let back: LearnedModel = load_weights_json(&json).expect("load");
    assert_eq!(back, m);
    // a trained model too
    let samples: Vec<SelectorSample> = (0..500)
        .map(|i| {
            let x = (i as f32 * 0.618).fract();
            let mut features = [x; NUM_FEATURES];
            features[Feature::Consistency.index()] = f32::NAN;
            SelectorSample {
                features,
                coarse_rel_error: if (i * 7919) % 13 < (x * 13.0) as usize {
                    0.05
                } else {
                    0.0
                },
            }
        })
        .collect();
    let t = fit_selector(&samples, &TrainOptions::default()).expect("fit");
    let back: LearnedModel =
        load_weights_json(&save_weights_json(&t).expect("save")).expect("load");
    assert_eq!(back, t);
    // corrupted files are rejected
    let bad = json.replace("\"depth_gradient\"", "\"depth_grad\"");
    assert!(matches!(
        load_weights_json::<LearnedModel>(&bad),
        Err(SelectError::InvalidWeights(_))
    ));
    assert!(matches!(
        load_weights_json::<LearnedModel>("{"),
        Err(SelectError::Json(_))
    ));
    let mut nonmono = m.clone();
    nonmono.calibration.edge.y = vec![0.5; nonmono.calibration.edge.x.len()];
    nonmono.calibration.edge.y[0] = 0.9;
    assert!(Selector::with_model(SelectOptions::default(), nonmono).is_err());
}
