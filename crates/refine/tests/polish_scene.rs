//! The full-resolution polish of unrefined depths on analytic scenes with exact GT.
use retrofit_testkit::planes as scene;

use retrofit_core::{BackboneView, Map2, Vec3};
use retrofit_refine::{PolishOptions, PolishOutput, RefineError, polish_sparse};
use scene::Plane;

mod support;
use support::*;

/// A depth `steps` coarse plane steps nearer (in inverse depth) than the nearest coarse plane.
fn quantize_off(z: f32, steps: f64) -> f32 {
    let k = ((1.0 / f64::from(z) - 1.0 / NEAR) / -rho_step()).round();
    (1.0 / (1.0 / NEAR - (k - steps) * rho_step())) as f32
}

fn run(
    s: &Scene,
    pixels: &[(u32, u32)],
    centres: &[f32],
    opts: &PolishOptions,
) -> Result<PolishOutput, RefineError> {
    run_on(s, &coarse_view(s, s.gt_low.clone()), pixels, centres, opts)
}

fn run_on(
    s: &Scene,
    coarse: &BackboneView,
    pixels: &[(u32, u32)],
    centres: &[f32],
    opts: &PolishOptions,
) -> Result<PolishOutput, RefineError> {
    polish_sparse(&input(s, coarse, pixels), centres, opts)
}

fn slanted() -> Scene {
    let n = Vec3::new(0.5, 0.0, 0.75f64.sqrt());
    build(&[Plane {
        n,
        offset: n.dot(&Vec3::new(0.0, 0.0, 4.0)),
        clip: None,
        flat: None,
        seed: 5,
        scale: 0.04,
    }])
}

/// Every pixel away from the border whose GT is inside the depth range.
fn interior(s: &Scene) -> Vec<(u32, u32)> {
    (20..460u32)
        .flat_map(|r| (20..620u32).map(move |c| (c, r)))
        .filter(|&(c, r)| {
            let z = f64::from(*s.gt.get(c as usize, r as usize));
            z > NEAR && z < FAR
        })
        .collect()
}

/// Errors in coarse plane steps of inverse depth, `NaN` where `depth` is not finite.
fn errors(s: &Scene, pixels: &[(u32, u32)], depth: &[f32]) -> Vec<f64> {
    pixels
        .iter()
        .zip(depth)
        .map(|(&(c, r), &d)| {
            let gt = 1.0 / f64::from(*s.gt.get(c as usize, r as usize));
            (1.0 / f64::from(d) - gt).abs() / rho_step()
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn polish_makes_the_upsampled_coarse_depth_of_a_slanted_plane_accurate() {
    let s = slanted();
    // the coarse depth: GT at low resolution snapped to the coarse planes, upsampled nearest
    let up = s.gt_low.map(|&z| quantize_off(z, 0.0)).resize_nearest(W, H);
    let pixels = interior(&s);
    assert!(pixels.len() > 200_000);
    let centres: Vec<f32> = pixels
        .iter()
        .map(|&(c, r)| *up.get(c as usize, r as usize))
        .collect();
    let out = run(&s, &pixels, &centres, &PolishOptions::default()).expect("polish");
    let acc = out.accepted as f64 / pixels.len() as f64;
    assert!(acc > 0.95, "accepted {acc}");
    let ep = errors(&s, &pixels, &out.depth);
    let ec = errors(&s, &pixels, &centres);
    let within = ep.iter().filter(|e| **e < 0.1).count() as f64 / out.accepted as f64;
    assert!(within > 0.95, "{within} of the accepted within 0.1 step");
    let (mp, mc) = (median(&ep), median(&ec));
    assert!(
        mp < 0.05 && mp < 0.2 * mc,
        "median {mp} vs coarse {mc} steps"
    );
    // rejected pixels have no depth, accepted ones a cost within the limit
    for (d, c) in out.depth.iter().zip(&out.best_cost) {
        assert!(d.is_nan() || *c <= PolishOptions::default().max_cost);
    }
}

#[test]
fn a_depth_beyond_the_window_is_rejected_or_walked_back() {
    let s = slanted();
    // two coarse steps off: outside ±2 lattice steps of ½ step, so the minimum lies at the
    // window's end
    let pixels: Vec<(u32, u32)> = interior(&s).into_iter().step_by(13).collect();
    let centres: Vec<f32> = pixels
        .iter()
        .map(|&(c, r)| quantize_off(*s.gt.get(c as usize, r as usize), 2.0))
        .collect();
    // (fronto-parallel windows around the given centres: slanted planes take their centre from
    // the coarse depth, here the exact GT)
    let stay = PolishOptions {
        max_recentre: 0,
        slanted: false,
        ..Default::default()
    };
    let out = run(&s, &pixels, &centres, &stay).expect("polish");
    assert!(
        (out.accepted as f64) < 0.05 * pixels.len() as f64,
        "accepted {} of {}",
        out.accepted,
        pixels.len()
    );
    // re-centring twice walks the window the 4 lattice steps back to the surface
    let walk = PolishOptions {
        max_recentre: 2,
        slanted: false,
        ..Default::default()
    };
    let out = run(&s, &pixels, &centres, &walk).expect("polish");
    assert!(
        out.accepted as f64 > 0.9 * pixels.len() as f64,
        "accepted {} of {}",
        out.accepted,
        pixels.len()
    );
    let e = errors(&s, &pixels, &out.depth);
    assert!(median(&e) < 0.05, "median {}", median(&e));
}

#[test]
fn tiles_and_subsets_change_no_result() {
    let s = build(&edge_scene());
    let up = s.gt_low.map(|&z| quantize_off(z, 0.0)).resize_nearest(W, H);
    let all: Vec<(u32, u32)> = (140..200u32)
        .flat_map(|r| (230..310u32).map(move |c| (c, r)))
        .collect();
    let centre = |p: &[(u32, u32)]| -> Vec<f32> {
        p.iter()
            .map(|&(c, r)| {
                // every 5th pixel one step off, so that some walk and some are rejected
                let z = *up.get(c as usize, r as usize);
                if (c + r) % 5 == 0 {
                    quantize_off(z, 1.5)
                } else {
                    z
                }
            })
            .collect()
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let opts = |tile| PolishOptions {
        tile,
        max_recentre: 2,
        slanted: false,
        ..Default::default()
    };
    let one = run(&s, &all, &centre(&all), &opts(4)).expect("polish");
    assert!(one.accepted > 0 && one.accepted < all.len());
    for t in [7, 16, 64] {
        let o = run(&s, &all, &centre(&all), &opts(t)).expect("polish");
        assert_eq!(bits(&o.depth), bits(&one.depth), "tile {t}");
        assert_eq!(bits(&o.best_cost), bits(&one.best_cost), "tile {t}");
    }
    let sub: Vec<(u32, u32)> = all.iter().copied().step_by(3).collect();
    let o = run(&s, &sub, &centre(&sub), &opts(16)).expect("polish");
    let want: Vec<f32> = one.depth.iter().copied().step_by(3).collect();
    assert_eq!(bits(&o.depth), bits(&want));
}

#[test]
fn input_errors() {
    let s = slanted();
    let pixels = vec![(10u32, 10u32), (20, 20)];
    let opts = PolishOptions::default();
    assert!(matches!(
        run(&s, &pixels, &[4.0], &opts),
        Err(RefineError::InvalidInput(_))
    ));
    assert!(matches!(
        run(&s, &[(W as u32, 0)], &[4.0], &opts),
        Err(RefineError::PixelOutOfBounds { .. })
    ));
    let bad = PolishOptions {
        radius: 0,
        ..Default::default()
    };
    assert!(matches!(
        run(&s, &pixels, &[4.0, 4.0], &bad),
        Err(RefineError::InvalidOptions(_))
    ));
    // no usable centre: nothing polished, no error
    let out = run(&s, &pixels, &[f32::NAN, -1.0], &opts).expect("polish");
    assert_eq!(out.accepted, 0);
    assert!(out.depth.iter().all(|d| d.is_nan()));
}

/// The coarse depth snapped to the coarse planes, at low resolution and upsampled nearest.
fn snapped(s: &Scene) -> (Map2<f32>, Map2<f32>) {
    let low = s.gt_low.map(|&z| quantize_off(z, 0.0));
    let up = low.resize_nearest(W, H);
    (low, up)
}

fn centres_of(up: &Map2<f32>, pixels: &[(u32, u32)]) -> Vec<f32> {
    pixels
        .iter()
        .map(|&(c, r)| *up.get(c as usize, r as usize))
        .collect()
}

#[test]
fn slanted_planes_recover_a_steep_plane_more_exactly_than_fronto_parallel_windows() {
    let s = tilted(60.0);
    let (low, up) = snapped(&s);
    let coarse = coarse_view(&s, low);
    let pixels: Vec<(u32, u32)> = interior(&s).into_iter().step_by(3).collect();
    assert!(pixels.len() > 20_000, "{}", pixels.len());
    let centres = centres_of(&up, &pixels);
    let fronto = PolishOptions {
        slanted: false,
        ..Default::default()
    };
    let slanted = PolishOptions {
        slanted: true,
        ..Default::default()
    };
    let of = run_on(&s, &coarse, &pixels, &centres, &fronto).expect("fronto");
    let os = run_on(&s, &coarse, &pixels, &centres, &slanted).expect("slanted");
    assert_eq!(of.slanted, 0);
    assert!(
        os.slanted as f64 > 0.9 * pixels.len() as f64,
        "{}",
        os.slanted
    );
    let (ef, es) = (
        errors(&s, &pixels, &of.depth),
        errors(&s, &pixels, &os.depth),
    );
    let share = |e: &[f64], t: f64| e.iter().filter(|x| **x < t).count() as f64 / e.len() as f64;
    let (mf, ms) = (median(&ef), median(&es));
    eprintln!(
        "fronto: accepted {} median {mf:.4} within 0.05 {:.3}; slanted: accepted {} median {ms:.4} within 0.05 {:.3}",
        of.accepted,
        share(&ef, 0.05),
        os.accepted,
        share(&es, 0.05)
    );
    assert!(
        os.accepted >= of.accepted,
        "{} vs {}",
        os.accepted,
        of.accepted
    );
    // measured: median 0.029 against 0.075 coarse steps, 75 % within 0.05 against 35 %
    assert!(
        ms < 0.04 && ms < 0.5 * mf,
        "median {ms} vs fronto {mf} steps"
    );
    assert!(share(&es, 0.05) > 0.65 && share(&es, 0.05) > 1.5 * share(&ef, 0.05));
}

#[test]
fn degenerate_or_grazing_planes_fall_back_to_fronto_parallel_windows() {
    let s = tilted(60.0);
    let (mut low, up) = snapped(&s);
    let pixels: Vec<(u32, u32)> = interior(&s).into_iter().step_by(7).collect();
    let centres = centres_of(&up, &pixels);
    let fronto = PolishOptions {
        slanted: false,
        ..Default::default()
    };
    let of = run_on(
        &s,
        &coarse_view(&s, low.clone()),
        &pixels,
        &centres,
        &fronto,
    )
    .expect("fronto");
    // every plane is beyond a 20° limit (the 60° plane, its slope fitted to the snapped
    // coarse depth at least 30° off): all fall back, to the fronto-parallel bits
    let grazing = PolishOptions {
        slanted: true,
        max_slant_deg: 20.0,
        ..Default::default()
    };
    let og = run_on(
        &s,
        &coarse_view(&s, low.clone()),
        &pixels,
        &centres,
        &grazing,
    )
    .expect("g");
    assert_eq!(og.slanted, 0);
    assert_eq!(bits(&og.depth), bits(&of.depth));
    // holes (NaN) in the coarse depth: the pixels whose cell's 3×3 touches one fall back
    for y in 40..60 {
        for x in 60..80 {
            *low.get_mut(x, y) = f32::NAN;
        }
    }
    let slanted = PolishOptions {
        slanted: true,
        ..Default::default()
    };
    let oh = run_on(&s, &coarse_view(&s, low), &pixels, &centres, &slanted).expect("holes");
    let near_hole = |&(c, r): &(u32, u32)| {
        let (x, y) = (c as usize * LW / W, r as usize * LH / H);
        (59..=80).contains(&x) && (39..=60).contains(&y)
    };
    let mut n = 0;
    for (i, p) in pixels.iter().enumerate() {
        if near_hole(p) {
            n += 1;
            assert_eq!(oh.depth[i].to_bits(), of.depth[i].to_bits(), "{p:?}");
        }
    }
    assert!(n > 500, "{n} pixels by the hole");
    assert!(oh.slanted > 0 && oh.slanted + n <= pixels.len());
}

/// `one` (the polish of `all` at tile 4) is repeated bit for bit at tiles 7, 16 and 64, and on
/// every third pixel.
fn same_bits_at_other_tiles_and_on_a_subset(
    s: &Scene,
    coarse: &BackboneView,
    all: &[(u32, u32)],
    up: &Map2<f32>,
    one: &PolishOutput,
    opts: impl Fn(usize) -> PolishOptions,
) {
    for t in [7, 16, 64] {
        let o = run_on(s, coarse, all, &centres_of(up, all), &opts(t)).expect("polish");
        assert_eq!(bits(&o.depth), bits(&one.depth), "tile {t}");
        assert_eq!(bits(&o.best_cost), bits(&one.best_cost), "tile {t}");
    }
    let sub: Vec<(u32, u32)> = all.iter().copied().step_by(3).collect();
    let o = run_on(s, coarse, &sub, &centres_of(up, &sub), &opts(16)).expect("polish");
    let want: Vec<f32> = one.depth.iter().copied().step_by(3).collect();
    assert_eq!(bits(&o.depth), bits(&want));
}

#[test]
fn slanted_results_do_not_depend_on_tiles_or_subsets() {
    let s = tilted(60.0);
    let (low, up) = snapped(&s);
    let coarse = coarse_view(&s, low);
    let all: Vec<(u32, u32)> = (140..200u32)
        .flat_map(|r| (250..330u32).map(move |c| (c, r)))
        .collect();
    let opts = |tile| PolishOptions {
        tile,
        slanted: true,
        ..Default::default()
    };
    let one = run_on(&s, &coarse, &all, &centres_of(&up, &all), &opts(4)).expect("polish");
    assert!(one.slanted > all.len() / 2 && one.accepted > all.len() / 2);
    same_bits_at_other_tiles_and_on_a_subset(&s, &coarse, &all, &up, &one, opts);
}

/// A foreground plane at 3 m in front of a background at 5 m, with its edge at column 260; the
/// coarse depth fattens the foreground by 2 low-resolution cells (8 full-resolution pixels), as
/// the plane sweep does, and the polish starts from its nearest upsampling.
#[test]
fn edge_limit_rejects_fattened_depths() {
    let (s, coarse, pixels, centres) = fattened_edge(2);
    let rel = |d: f32, (c, r): (u32, u32)| {
        (f64::from(d) / f64::from(*s.gt.get(c as usize, r as usize)) - 1.0).abs()
    };
    // (accepted, accepted more than 1 % off)
    let score = |o: &PolishOutput| {
        let acc = o.depth.iter().filter(|d| d.is_finite()).count();
        let bad = pixels
            .iter()
            .zip(&o.depth)
            .filter(|(p, d)| d.is_finite() && rel(**d, **p) > 0.01)
            .count();
        (acc, bad)
    };
    // the limit alone (the edge neighbours change the depths it judges)
    let base = PolishOptions {
        slanted: false,
        edge_max_cost: None,
        edge_neighbours: 0,
        ..Default::default()
    };
    let plain = run_on(&s, &coarse, &pixels, &centres, &base).expect("polish");
    let limited = PolishOptions {
        edge_max_cost: Some(0.2),
        ..base.clone()
    };
    let lim = run_on(&s, &coarse, &pixels, &centres, &limited).expect("polish");
    let (pa, pb) = score(&plain);
    let (la, lb) = score(&lim);
    assert_eq!(plain.edge, 0);
    assert!(lim.edge > 0 && lim.edge < pixels.len());
    // the limit only rejects: every depth it keeps is the plain polish's, bit for bit
    for (a, b) in lim.depth.iter().zip(&plain.depth) {
        assert!(a.is_nan() || a.to_bits() == b.to_bits());
    }
    // measured: 11631 accepted, 660 of them more than 1 % off, without the limit; with it 95
    // fewer of the 2240 edge pixels are accepted, every one of them a wrong depth
    assert_eq!(pa - la, pb - lb, "accepted {pa} → {la}, bad {pb} → {lb}");
    assert!(pb - lb > 50, "bad {pb} → {lb}");
    // degenerate: 0 rejects every edge pixel and only those; the tolerance and the cost are
    // validated
    let drop = PolishOptions {
        edge_max_cost: Some(0.0),
        ..base.clone()
    };
    let d = run_on(&s, &coarse, &pixels, &centres, &drop).expect("polish");
    let accepted = d.depth.iter().filter(|x| x.is_finite()).count();
    assert!(accepted > 0 && accepted + d.edge <= pixels.len());
    for bad in [
        PolishOptions {
            edge_max_cost: Some(-0.1),
            ..base.clone()
        },
        PolishOptions {
            edge_max_cost: Some(0.6),
            ..base.clone()
        },
        PolishOptions {
            edge_tolerance: 0.0,
            ..base.clone()
        },
        PolishOptions {
            edge_tolerance: f64::NAN,
            ..base.clone()
        },
    ] {
        assert!(matches!(
            run_on(&s, &coarse, &pixels, &centres, &bad),
            Err(RefineError::InvalidOptions(_))
        ));
    }
}

/// The edge scene with its coarse depth fattened by `cells` cells, the pixels around the edge
/// and their centres (the nearest upsampling).
fn fattened_edge(cells: usize) -> (Scene, BackboneView, Vec<(u32, u32)>, Vec<f32>) {
    let s = build(&edge_scene());
    let q = s.gt_low.map(|&z| quantize_off(z, 0.0));
    let fat = fattened(&q, cells);
    let up = fat.resize_nearest(W, H);
    let coarse = coarse_view(&s, fat);
    let pixels: Vec<(u32, u32)> = (100..380u32)
        .flat_map(|r| (236..284u32).map(move |c| (c, r)))
        .collect();
    let centres = centres_of(&up, &pixels);
    (s, coarse, pixels, centres)
}

/// Where the coarse depth is fattened, the pixel's own search never reaches the background; its
/// neighbour cells' hypotheses bring it in, and the full-resolution window takes it.
#[test]
fn edge_neighbours_recover_the_background_of_fattened_depths() {
    let (s, coarse, pixels, centres) = fattened_edge(2);
    let rel = |d: f32, i: usize| {
        let (c, r) = pixels[i];
        (f64::from(d) / f64::from(*s.gt.get(c as usize, r as usize)) - 1.0).abs()
    };
    // the fattened pixels: background in the GT, the foreground's depth in the coarse map
    let fat: Vec<usize> = (0..pixels.len())
        .filter(|&i| rel(centres[i], i) > 0.2)
        .collect();
    assert_eq!(fat.len(), 2240);
    let within = |o: &PolishOutput, idx: &mut dyn Iterator<Item = usize>| {
        idx.filter(|&i| o.depth[i].is_finite() && rel(o.depth[i], i) <= 0.01)
            .count()
    };
    let off = |o: &PolishOutput| {
        (0..pixels.len())
            .filter(|&i| o.depth[i].is_finite() && rel(o.depth[i], i) > 0.01)
            .count()
    };
    for slanted in [false, true] {
        let base = PolishOptions {
            slanted,
            edge_max_cost: None,
            edge_neighbours: 0,
            ..Default::default()
        };
        let plain = run_on(&s, &coarse, &pixels, &centres, &base).expect("polish");
        assert_eq!((plain.neighbour_hypotheses, plain.from_neighbours), (0, 0));
        // today: not one fattened pixel gets the background's depth
        assert_eq!(within(&plain, &mut fat.iter().copied()), 0);
        let (all_plain, off_plain) = (within(&plain, &mut (0..pixels.len())), off(&plain));
        let mut got = vec![];
        for n in [1, 2] {
            let opts = PolishOptions {
                edge_neighbours: n,
                ..base.clone()
            };
            let o = run_on(&s, &coarse, &pixels, &centres, &opts).expect("polish");
            let fixed = within(&o, &mut fat.iter().copied());
            let (all, bad) = (within(&o, &mut (0..pixels.len())), off(&o));
            assert!(o.neighbour_hypotheses > 0 && o.from_neighbours >= fixed);
            // a neighbour's hypothesis only ever replaces a worse match
            for i in 0..pixels.len() {
                if o.depth[i].to_bits() != plain.depth[i].to_bits() && plain.depth[i].is_finite() {
                    assert!(o.best_cost[i] < plain.best_cost[i], "pixel {i}");
                }
            }
            assert!(
                all > all_plain && bad < off_plain,
                "n {n}: {all_plain} → {all}, {off_plain} → {bad}"
            );
            got.push((fixed, all, bad));
        }
        // measured (either plane model): of the 2240 fattened pixels, 3×3 neighbours fix 1120
        // and 5×5 fix 1895; the pixels within 1 % of the GT go from 10971 to 12866 (5×5), those
        // more than 1 % off from 660 to 377: the rest are the pixels whose window straddles the
        // edge
        eprintln!("slanted {slanted}: {all_plain} / {off_plain} → {got:?}");
        assert!(got[0].0 > 900 && got[1].0 > 1800, "{got:?}");
        assert!(got[1].2 < 400, "{got:?}");
    }
}

/// Only the surfaces behind a pixel's own are its neighbours' hypotheses: the pixels that start
/// on the background next to the fattened foreground (edge pixels, with the foreground in their
/// neighbourhood) search nothing more, the same bits as without neighbours; those that start on
/// the foreground search the background.
#[test]
fn edge_neighbours_search_only_behind_the_pixel() {
    let (s, coarse, pixels, centres) = fattened_edge(2);
    let (back, front): (Vec<usize>, Vec<usize>) =
        (0..pixels.len()).partition(|&i| centres[i] > 4.0);
    assert!(!back.is_empty() && !front.is_empty());
    for slanted in [false, true] {
        let opts = |n| PolishOptions {
            slanted,
            edge_neighbours: n,
            ..Default::default()
        };
        let pick = |idx: &[usize]| -> (Vec<(u32, u32)>, Vec<f32>) {
            idx.iter().map(|&i| (pixels[i], centres[i])).unzip()
        };
        let (bp, bc) = pick(&back);
        let none = run_on(&s, &coarse, &bp, &bc, &opts(0)).expect("polish");
        for n in [1, 2] {
            let o = run_on(&s, &coarse, &bp, &bc, &opts(n)).expect("polish");
            assert!(o.edge > 0, "the background next to the edge is an edge");
            assert_eq!(o.neighbour_hypotheses, 0, "slanted {slanted}, n {n}");
            assert_eq!(bits(&o.depth), bits(&none.depth));
        }
        let (fp, fc) = pick(&front);
        let o = run_on(&s, &coarse, &fp, &fc, &opts(1)).expect("polish");
        assert!(o.neighbour_hypotheses > 0 && o.from_neighbours > 0);
    }
}

/// Where the neighbours agree with the pixel, or have no depth, or lie outside the map, there is
/// nothing to add: the same bits as without, and the tiles change nothing.
#[test]
fn edge_neighbours_degenerate_cases() {
    // a fronto-parallel plane: every neighbour is the pixel's own depth
    let mut wall = Plane::z(4.0, 3);
    wall.scale = 0.04;
    let s = build(&[wall]);
    let mut low = s.gt_low.map(|&z| quantize_off(z, 0.0));
    // a hole of 3×3 cells: an edge (no depth), but the holes give no hypothesis
    for y in 60..63 {
        for x in 80..83 {
            *low.get_mut(x, y) = f32::NAN;
        }
    }
    let up = low.resize_nearest(W, H);
    let coarse = coarse_view(&s, low);
    // around the hole, and along the map's border
    let pixels: Vec<(u32, u32)> = (230..262u32)
        .flat_map(|r| (310..342u32).map(move |c| (c, r)))
        .chain((0..H as u32).map(|r| (0, r)))
        .chain((0..W as u32).map(|c| (c, H as u32 - 1)))
        .collect();
    let centres = centres_of(&up, &pixels);
    let base = PolishOptions::default();
    let plain = run_on(&s, &coarse, &pixels, &centres, &base).expect("polish");
    assert!(plain.accepted > 500);
    for slanted in [false, true] {
        let o = |n| PolishOptions {
            edge_neighbours: n,
            slanted,
            ..base.clone()
        };
        let a = run_on(&s, &coarse, &pixels, &centres, &o(0)).expect("polish");
        let b = run_on(&s, &coarse, &pixels, &centres, &o(2)).expect("polish");
        assert_eq!((b.neighbour_hypotheses, b.from_neighbours), (0, 0));
        assert_eq!(bits(&a.depth), bits(&b.depth));
        assert_eq!(bits(&a.best_cost), bits(&b.best_cost));
    }
    // a fattened edge along the border, at any tile size and on a subset: the same bits
    let (s, coarse, _, _) = fattened_edge(2);
    let up = coarse.depth.resize_nearest(W, H);
    let all: Vec<(u32, u32)> = (0..24u32)
        .flat_map(|r| (236..284u32).map(move |c| (c, r)))
        .collect();
    let opts = |tile| PolishOptions {
        tile,
        slanted: true,
        edge_neighbours: 2,
        ..Default::default()
    };
    let one = run_on(&s, &coarse, &all, &centres_of(&up, &all), &opts(4)).expect("polish");
    assert!(one.from_neighbours > 50, "{}", one.from_neighbours);
    same_bits_at_other_tiles_and_on_a_subset(&s, &coarse, &all, &up, &one, opts);
    // the bad values are refused
    for n in [3, 100] {
        let bad = PolishOptions {
            edge_neighbours: n,
            ..Default::default()
        };
        assert!(matches!(
            run_on(&s, &coarse, &all, &centres_of(&up, &all), &bad),
            Err(RefineError::InvalidOptions(_))
        ));
    }
}

/// The fill ([`PolishOptions::fill_radius`], run as the pipeline runs it). The coarse depth
/// misses one cell of the foreground inside it (columns 200..204: a hole between foreground
/// pixels, as a cable's missed pixels lie between its matched ones) and the foreground's last
/// two cells before its edge (columns 252..260), so the polish searches the background there
/// and drops those pixels. The fill closes the hole in one round and brings the edge's
/// foreground back 3 px a round; the background keeps its own depth, and the fill's 3 × 3
/// window brings back more of the foreground than the polish's 7 × 7 at the same cost limit.
#[test]
fn the_fill_closes_a_hole_in_a_foreground_that_the_coarse_depth_missed() {
    let s = build(&edge_scene());
    let q = s.gt_low.map(|&z| quantize_off(z, 0.0));
    let bg = *q.get(70, 60);
    let thinned = Map2::from_fn(LW, LH, |x, y| match x {
        50 | 63 | 64 => bg,
        _ => *q.get(x, y),
    });
    let up = thinned.resize_nearest(W, H);
    let coarse = coarse_view(&s, thinned);
    let pixels: Vec<(u32, u32)> = (100..380u32)
        .flat_map(|r| (180..284u32).map(move |c| (c, r)))
        .collect();
    let opts = PolishOptions::default();
    let out = run_on(&s, &coarse, &pixels, &centres_of(&up, &pixels), &opts).expect("polish");
    let mut depth = Map2::filled(W, H, f32::NAN);
    for (&(c, r), &d) in pixels.iter().zip(&out.depth) {
        *depth.get_mut(c as usize, r as usize) = d;
    }
    // per column, how many of its 280 rows are within 1 % of GT
    let per_col = |d: &Map2<f32>, cols: std::ops::Range<usize>| -> Vec<usize> {
        cols.map(|c| {
            (100..380)
                .filter(|&r| {
                    let z = *d.get(c, r);
                    z.is_finite() && (f64::from(z) / f64::from(*s.gt.get(c, r)) - 1.0).abs() <= 0.01
                })
                .count()
        })
        .collect()
    };
    // the background's pixels with the foreground's depth, per background column
    let bleed = |d: &Map2<f32>| -> Vec<usize> {
        (260..284)
            .map(|c| {
                (100..380)
                    .filter(|&r| d.get(c, r).is_finite() && *d.get(c, r) < 4.0)
                    .count()
            })
            .collect()
    };
    assert!(per_col(&depth, 200..204).iter().all(|&n| n == 0));
    assert!(per_col(&depth, 252..260).iter().all(|&n| n == 0));
    let polished = depth;
    // the fill after 1, then 2, rounds (each the same bits at another tile size): per round
    // the missed columns within 1 % of GT and the background's pixels at the foreground's depth
    let fill = |opts: &PolishOptions| {
        (1..=opts.fill_rounds)
            .map(|rounds| {
                let run = |tile| {
                    let mut depth = polished.clone();
                    let o = PolishOptions {
                        fill_rounds: rounds,
                        tile,
                        ..opts.clone()
                    };
                    retrofit_refine::fill_depth(&mut depth, &up, &o, H, |px, cs, fill| {
                        assert!(!fill.slanted && fill.edge_neighbours == 0);
                        assert_eq!(fill.fill_radius, 0);
                        Ok(run_on(&s, &coarse, px, cs, fill)?.depth)
                    })
                    .expect("fill");
                    depth
                };
                let depth = run(opts.tile);
                assert_eq!(bits(run(4).as_slice()), bits(depth.as_slice()));
                (
                    per_col(&depth, 200..204),
                    per_col(&depth, 252..260),
                    bleed(&depth),
                )
            })
            .collect::<Vec<_>>()
    };
    // measured: round 1 closes the hole and brings back the 3 columns next to the edge's
    // matched foreground, round 2 three more (276 / 252 / 214 of 280 rows); no background
    // pixel gets the foreground's depth
    let rounds = fill(&opts);
    eprintln!("{rounds:?}");
    let (h1, e1, b1) = &rounds[0];
    assert!(h1.iter().all(|&n| n > 270), "{rounds:?}");
    assert!(e1[..3].iter().all(|&n| n > 270) && e1[3..].iter().all(|&n| n == 0));
    let (h2, e2, b2) = &rounds[1];
    assert_eq!(h1, h2, "{rounds:?}");
    assert!(e2[3] > 270 && e2[4] > 240 && e2[5] > 200, "{rounds:?}");
    assert!(e2[6..].iter().all(|&n| n == 0), "{rounds:?}");
    assert!(b1.iter().chain(b2).all(|&n| n == 0), "{rounds:?}");
    // the polish's 7 × 7 window at the same limit brings back less of the third column
    let wide = fill(&PolishOptions {
        fill_window: 7,
        ..opts.clone()
    });
    eprintln!("{wide:?}");
    assert!(wide[1].1[5] + 30 < e2[5], "{wide:?}");
    // a longer reach (radius 5, three rounds) brings back the last columns too, and gives the
    // background's first two columns a few of the foreground's depths (27 of 560 pixels)
    let far = fill(&PolishOptions {
        fill_radius: 5,
        fill_rounds: 3,
        ..opts.clone()
    });
    eprintln!("{far:?}");
    let (_, e3, b3) = &far[2];
    assert!(e3[6] > 150 && e3[7] > 50, "{far:?}");
    assert!(b3[..2].iter().sum::<usize>() < 60, "{far:?}");
    assert!(b3[2..].iter().all(|&n| n == 0), "{far:?}");
    // without the extension beside edges only the hole is filled (its first and last column in
    // round 2, between the foreground and round 1's), and beside the edge the few pixels
    // between two that an uneven polish left
    let holes_only = fill(&PolishOptions {
        fill_extend_max_cost: None,
        ..opts.clone()
    });
    eprintln!("{holes_only:?}");
    let (h1, e1, _) = &holes_only[0];
    assert!(
        h1[1] > 270 && h1[2] > 270 && h1[0] + h1[3] < 100,
        "{holes_only:?}"
    );
    let (h2, e2, b2) = &holes_only[1];
    assert!(h2.iter().all(|&n| n > 250), "{holes_only:?}");
    assert!(e1.iter().chain(e2).sum::<usize>() < 40, "{holes_only:?}");
    assert!(b2.iter().all(|&n| n == 0), "{holes_only:?}");
}
