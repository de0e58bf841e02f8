//! Sparse refinement on analytic scenes with exact GT.
use retrofit_testkit::planes as scene;

use retrofit_core::{BackboneView, Map2, Vec3};
use retrofit_refine::{RefineError, RefineOptions, refine_sparse};
use scene::Plane;

mod support;
use support::*;

/// Snap a depth to the nearest coarse plane.
fn quantize(z: f32) -> f32 {
    let k = ((1.0 / f64::from(z) - 1.0 / NEAR) / -rho_step()).round();
    (1.0 / (1.0 / NEAR - k * rho_step())) as f32
}

fn run(
    s: &Scene,
    coarse: &BackboneView,
    selected: &[(u32, u32)],
    opts: &RefineOptions,
) -> Result<retrofit_refine::RefineOutput, RefineError> {
    refine_sparse(&input(s, coarse, selected), opts)
}

#[test]
fn fixes_a_coarse_map_fattened_across_a_depth_edge() {
    let s = build(&edge_scene());
    // coarse: GT snapped to the coarse planes, with the foreground fattened by 2 cells
    let q = s.gt_low.map(|&z| quantize(z));
    let coarse = coarse_view(&s, fattened(&q, 2));
    let up = coarse.depth.resize_nearest(W, H);
    let selected: Vec<(u32, u32)> = (100..380u32)
        .flat_map(|r| (236..284u32).map(move |c| (c, r)))
        .collect();
    let out = run(&s, &coarse, &selected, &RefineOptions::default()).expect("refine");
    assert_eq!(out.depth.len(), selected.len());
    let rel = |a: f32, b: f32| (f64::from(a) / f64::from(b) - 1.0).abs();
    let (mut bad_coarse, mut bad_refined, mut far_from_edge, mut far_ok) = (0, 0, 0, 0);
    let (mut err_c, mut err_r) = (0.0, 0.0);
    for (i, &(c, r)) in selected.iter().enumerate() {
        let gt = *s.gt.get(c as usize, r as usize);
        let ec = rel(*up.get(c as usize, r as usize), gt);
        let er = rel(out.depth[i], gt);
        err_c += ec;
        err_r += if er.is_finite() { er } else { 1.0 };
        bad_coarse += usize::from(ec > 0.01);
        bad_refined += usize::from(er.is_nan() || er > 0.01);
        if (c as i64 - 260).abs() >= 4 {
            far_from_edge += 1;
            far_ok += usize::from(er <= 0.01);
        }
        assert!((0.0..=1.0).contains(&out.entropy[i]) && (0.0..=1.0).contains(&out.confidence[i]));
    }
    let n = selected.len() as f64;
    assert!(
        bad_coarse as f64 > 0.15 * n,
        "the fattened coarse map should be bad: {bad_coarse}"
    );
    assert!(
        (bad_refined as f64) < 0.4 * bad_coarse as f64,
        "refined {bad_refined} vs coarse {bad_coarse} pixels off by > 1 %"
    );
    assert!(
        err_r < 0.3 * err_c,
        "mean rel. error {} vs {}",
        err_r / n,
        err_c / n
    );
    // what is left is the window-sized fattening of ZNCC itself, within half a window of the edge
    assert!(
        far_ok as f64 > 0.98 * far_from_edge as f64,
        "{far_ok}/{far_from_edge}"
    );
}

#[test]
fn refined_depths_on_a_slanted_plane_are_within_a_fine_step() {
    let n = Vec3::new(0.5, 0.0, 0.75f64.sqrt());
    let plane = Plane {
        n,
        offset: n.dot(&Vec3::new(0.0, 0.0, 4.0)),
        clip: None,
        flat: None,
        seed: 5,
        scale: 0.04,
    };
    let s = build(&[plane]);
    let coarse = coarse_view(&s, s.gt_low.map(|&z| quantize(z)));
    let up = coarse.depth.resize_nearest(W, H);
    let selected: Vec<(u32, u32)> = (20..460u32)
        .step_by(7)
        .flat_map(|r| (20..620u32).step_by(5).map(move |c| (c, r)))
        .filter(|&(c, r)| {
            (f64::from(*s.gt.get(c as usize, r as usize))).clamp(NEAR, FAR)
                == f64::from(*s.gt.get(c as usize, r as usize))
        })
        .collect();
    assert!(selected.len() > 4000);
    let out = run(&s, &coarse, &selected, &RefineOptions::default()).expect("refine");
    let step = rho_step();
    let mut errs_r = vec![];
    let mut errs_c = vec![];
    for (i, &(c, r)) in selected.iter().enumerate() {
        let gt = 1.0 / f64::from(*s.gt.get(c as usize, r as usize));
        errs_r.push((1.0 / f64::from(out.depth[i]) - gt).abs() / step);
        errs_c.push((1.0 / f64::from(*up.get(c as usize, r as usize)) - gt).abs() / step);
    }
    let within = errs_r.iter().filter(|e| **e < 0.25).count();
    assert!(
        within as f64 > 0.95 * errs_r.len() as f64,
        "{within}/{}",
        errs_r.len()
    );
    errs_r.sort_by(f64::total_cmp);
    errs_c.sort_by(f64::total_cmp);
    let (mr, mc) = (errs_r[errs_r.len() / 2], errs_c[errs_c.len() / 2]);
    assert!(
        mr < 0.1 && mr < 0.5 * mc,
        "median error {mr} vs coarse {mc} (coarse steps)"
    );
}

#[test]
fn wide_search_fixes_gross_mismatches_and_tiles_match_single_pixels() {
    let mut p = Plane::z(4.0, 8);
    p.scale = 0.04;
    let s = build(&[p]);
    // a coarse map 12 coarse steps off everywhere
    let wrong = (1.0 / (1.0 / 4.0 - 12.0 * rho_step())) as f32;
    let coarse = coarse_view(&s, Map2::filled(LW, LH, wrong));
    let selected: Vec<(u32, u32)> = (200..216u32)
        .flat_map(|r| (300..316u32).map(move |c| (c, r)))
        .collect();
    let off = |o: &retrofit_refine::RefineOutput| {
        o.depth
            .iter()
            .map(|&d| (1.0 / f64::from(d) - 0.25).abs() / rho_step())
            .fold(0.0f64, f64::max)
    };
    let narrow = run(
        &s,
        &coarse,
        &selected,
        &RefineOptions {
            wide_search_threshold: 2.0,
            ..Default::default()
        },
    )
    .expect("refine");
    assert!(
        off(&narrow) > 5.0,
        "without the wide search the pixel stays wrong"
    );
    let wide = run(&s, &coarse, &selected, &RefineOptions::default()).expect("refine");
    assert!(off(&wide) < 0.25, "wide search error {} steps", off(&wide));
    assert!(wide.best_cost.iter().all(|&c| c < 0.1));
    assert_eq!(
        wide.wide_searched,
        selected.len(),
        "every pixel was poorly matched"
    );
    // the tiled result is bit-identical to refining each pixel alone, with or without the
    // wide search (a pixel's result does not depend on the rest of the selection)
    let good = coarse_view(&s, Map2::filled(LW, LH, quantize(4.1)));
    let tiled = run(&s, &good, &selected, &RefineOptions::default()).expect("refine");
    assert!(off(&tiled) < 0.25);
    assert_eq!(
        tiled.wide_searched, 0,
        "a good coarse map on a textured plane needs no wide search"
    );
    for &i in &[0usize, 17, 100, 255] {
        let one = run(&s, &good, &selected[i..=i], &RefineOptions::default()).expect("refine");
        assert_eq!(one.depth[0].to_bits(), tiled.depth[i].to_bits(), "{i}");
        assert_eq!(one.entropy[0].to_bits(), tiled.entropy[i].to_bits(), "{i}");
        assert_eq!(
            one.confidence[0].to_bits(),
            tiled.confidence[i].to_bits(),
            "{i}"
        );
        let one_wide =
            run(&s, &coarse, &selected[i..=i], &RefineOptions::default()).expect("refine");
        assert_eq!(one_wide.depth[0].to_bits(), wide.depth[i].to_bits(), "{i}");
    }
    // a scattered subset (several pixels per cell, different tile boxes) gives the same bits
    let subset: Vec<(u32, u32)> = selected.iter().copied().step_by(3).collect();
    let part = run(&s, &good, &subset, &RefineOptions::default()).expect("refine");
    for (k, i) in (0..selected.len()).step_by(3).enumerate() {
        assert_eq!(part.depth[k].to_bits(), tiled.depth[i].to_bits(), "{i}");
        assert_eq!(
            part.best_cost[k].to_bits(),
            tiled.best_cost[i].to_bits(),
            "{i}"
        );
    }
}

#[test]
fn tiling_changes_no_result() {
    let s = build(&edge_scene());
    // fattened across the edge, 12 coarse steps off in a block of cells (wide search) and 3
    // steps off in another (re-centring)
    let q = s.gt_low.map(|&z| quantize(z));
    let off = |z: f32, steps: f64| (1.0 / (1.0 / f64::from(z) - steps * rho_step())) as f32;
    let coarse = Map2::from_fn(LW, LH, |c, r| {
        let fat = (c.saturating_sub(2)..(c + 3).min(LW))
            .map(|x| *q.get(x, r))
            .fold(f32::INFINITY, f32::min);
        if (40..44).contains(&r) && (70..75).contains(&c) {
            off(fat, 12.0)
        } else if (44..47).contains(&r) && (66..70).contains(&c) {
            off(fat, 3.0)
        } else {
            fat
        }
    });
    let coarse = coarse_view(&s, coarse);
    // whole cells at the edge and in the wrong block, and a scattered part of other cells
    let mut selected: Vec<(u32, u32)> = (150..190u32)
        .flat_map(|r| (240..300u32).map(move |c| (c, r)))
        .collect();
    selected.extend(
        (100..150u32)
            .flat_map(|r| (200..320u32).map(move |c| (c, r)))
            .step_by(7),
    );
    for stride in [2, 1] {
        let opts = |tile_cells| RefineOptions {
            tile_cells,
            coarse_stride: stride,
            ..Default::default()
        };
        let one = run(&s, &coarse, &selected, &opts(1)).expect("refine");
        assert!(
            one.wide_searched > 0 && one.recentred > 0,
            "{} {}",
            one.wide_searched,
            one.recentred
        );
        for t in [2, 3, 5] {
            let tiled = run(&s, &coarse, &selected, &opts(t)).expect("refine");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&tiled.depth),
                bits(&one.depth),
                "tile {t}, stride {stride}"
            );
            assert_eq!(bits(&tiled.entropy), bits(&one.entropy));
            assert_eq!(bits(&tiled.confidence), bits(&one.confidence));
            assert_eq!(bits(&tiled.best_cost), bits(&one.best_cost));
            assert_eq!(
                (tiled.wide_searched, tiled.recentred, tiled.cells),
                (one.wide_searched, one.recentred, one.cells)
            );
        }
    }
}

#[test]
fn input_errors() {
    let mut p = Plane::z(4.0, 8);
    p.scale = 0.04;
    let s = build(&[p]);
    let coarse = coarse_view(&s, Map2::filled(LW, LH, 4.0));
    assert!(matches!(
        run(&s, &coarse, &[(640, 0)], &RefineOptions::default()),
        Err(RefineError::PixelOutOfBounds { col: 640, .. })
    ));
    let input = retrofit_refine::RefineInput {
        sources: vec![],
        ..input(&s, &coarse, &[(1, 1)])
    };
    assert_eq!(
        refine_sparse(&input, &RefineOptions::default()),
        Err(RefineError::NoSources)
    );
    let empty = run(&s, &coarse, &[], &RefineOptions::default()).expect("empty selection");
    assert!(empty.depth.is_empty());
}

/// On an untextured region ZNCC is undefined at every depth: the local best stays "poor", but
/// the default texture gate (`wide_search_min_std`) spares it the wide search, which could only
/// find another meaningless minimum. Without the gate every such pixel takes it.
#[test]
fn untextured_pixels_skip_the_wide_search() {
    let mut p = Plane::z(4.0, 8);
    p.scale = 0.04;
    p.flat = Some((Vec3::x(), 0.0)); // x > 0 (the right half of the image) is constant grey
    let s = build(&[p]);
    let wrong = (1.0 / (1.0 / 4.0 - 12.0 * rho_step())) as f32;
    let coarse = coarse_view(&s, Map2::filled(LW, LH, wrong));
    let flat: Vec<(u32, u32)> = (200..216u32)
        .flat_map(|r| (500..516u32).map(move |c| (c, r)))
        .collect();
    let gated = run(&s, &coarse, &flat, &RefineOptions::default()).expect("refine");
    assert_eq!(gated.wide_searched, 0);
    let ungated = run(
        &s,
        &coarse,
        &flat,
        &RefineOptions {
            wide_search_min_std: 0.0,
            ..Default::default()
        },
    )
    .expect("refine");
    assert_eq!(ungated.wide_searched, flat.len());
}

/// The coarse-to-fine search (every 2nd lattice step, then the steps around the best) finds
/// the same minimum as the exhaustive one on a textured plane: every depth within a quarter
/// of a fine step of the exhaustive answer and of the GT.
#[test]
fn coarse_to_fine_matches_the_exhaustive_search() {
    let mut p = Plane::z(4.0, 3);
    p.scale = 0.04;
    let s = build(&[p]);
    // a coarse map off by a fraction of a coarse step, as the backbone's are
    let coarse = coarse_view(
        &s,
        Map2::filled(LW, LH, (1.0 / (0.25 + 0.6 * rho_step())) as f32),
    );
    let selected: Vec<(u32, u32)> = (100..380u32)
        .step_by(7)
        .flat_map(|r| (100..540u32).step_by(5).map(move |c| (c, r)))
        .collect();
    let exhaustive = RefineOptions {
        coarse_stride: 1,
        ..Default::default()
    };
    assert_eq!(RefineOptions::default().coarse_stride, 2);
    let a = run(&s, &coarse, &selected, &exhaustive).expect("refine");
    let b = run(&s, &coarse, &selected, &RefineOptions::default()).expect("refine");
    let fine = rho_step() / RefineOptions::default().sub_steps as f64;
    for (i, (&da, &db)) in a.depth.iter().zip(&b.depth).enumerate() {
        let (ra, rb) = (1.0 / f64::from(da), 1.0 / f64::from(db));
        assert!((ra - rb).abs() < 0.25 * fine, "pixel {i}: {da} vs {db}");
        assert!((rb - 0.25).abs() < 0.5 * fine, "pixel {i}: {db} vs GT 4");
    }
}

/// Errors in coarse plane steps of inverse depth (∞ where `depth` is not finite).
fn step_errors(s: &Scene, selected: &[(u32, u32)], depth: &[f32]) -> Vec<f64> {
    selected
        .iter()
        .zip(depth)
        .map(|(&(c, r), &d)| {
            let gt = 1.0 / f64::from(*s.gt.get(c as usize, r as usize));
            let e = (1.0 / f64::from(d) - gt).abs() / rho_step();
            if e.is_finite() { e } else { f64::INFINITY }
        })
        .collect()
}

#[test]
fn slanted_planes_make_the_refiner_exact_on_a_steep_plane_at_any_tiling() {
    let s = tilted(60.0);
    let coarse = coarse_view(&s, s.gt_low.map(|&z| quantize(z)));
    let selected = grid_in_range(&s, (4, 5));
    assert!(selected.len() > 5000, "{}", selected.len());
    let slanted = |tile_cells| RefineOptions {
        slanted: true,
        tile_cells,
        ..Default::default()
    };
    let fronto = run(&s, &coarse, &selected, &RefineOptions::default()).expect("fronto");
    let out = run(&s, &coarse, &selected, &slanted(2)).expect("slanted");
    assert_eq!(fronto.slanted, 0);
    let n = selected.len() as f64;
    assert!(out.slanted as f64 > 0.5 * n, "{} of {n}", out.slanted);
    // the gate's inputs are the fronto-parallel candidates'
    assert_eq!(bits(&out.entropy), bits(&fronto.entropy));
    assert_eq!(bits(&out.confidence), bits(&fronto.confidence));
    // a slanted depth is taken only at a lower cost
    for i in 0..selected.len() {
        if out.depth[i].to_bits() != fronto.depth[i].to_bits() {
            assert!(out.best_cost[i] < fronto.best_cost[i], "pixel {i}");
        }
    }
    let (mut ef, mut es) = (
        step_errors(&s, &selected, &fronto.depth),
        step_errors(&s, &selected, &out.depth),
    );
    let within = |e: &[f64], t: f64| e.iter().filter(|x| **x < t).count() as f64 / n;
    eprintln!(
        "within 0.05 steps: fronto {:.3}, slanted {:.3}",
        within(&ef, 0.05),
        within(&es, 0.05)
    );
    ef.sort_by(f64::total_cmp);
    es.sort_by(f64::total_cmp);
    let (mf, ms) = (ef[ef.len() / 2], es[es.len() / 2]);
    assert!(ms < 0.7 * mf, "median {ms} vs fronto {mf} coarse steps");
    assert!(within(&es, 0.05) > within(&ef, 0.05) + 0.1);
    // the same bits at any tiling, and for any subset of the pixels
    for t in [1, 3] {
        let tiled = run(&s, &coarse, &selected, &slanted(t)).expect("tiled");
        assert_eq!(bits(&tiled.depth), bits(&out.depth), "tile {t}");
        assert_eq!(bits(&tiled.best_cost), bits(&out.best_cost), "tile {t}");
        assert_eq!(tiled.slanted, out.slanted);
    }
    let half: Vec<(u32, u32)> = selected.iter().copied().step_by(3).collect();
    let sub = run(&s, &coarse, &half, &slanted(2)).expect("subset");
    let whole: Vec<f32> = out.depth.iter().copied().step_by(3).collect();
    assert_eq!(bits(&sub.depth), bits(&whole));
}

#[test]
fn slanted_refiner_falls_back_to_fronto_parallel_at_edges_holes_and_grazing_planes() {
    // two fronto-parallel planes: zero slopes, and degenerate fits across the edge; and the
    // steep plane with holes in its coarse depth and a grazing limit its fits exceed
    let edge = build(&edge_scene());
    let q = edge.gt_low.map(|&z| quantize(z));
    let coarse = coarse_view(&edge, fattened(&q, 2));
    let selected: Vec<(u32, u32)> = (100..380u32)
        .step_by(3)
        .flat_map(|r| (200..320u32).map(move |c| (c, r)))
        .collect();
    let slanted = RefineOptions {
        slanted: true,
        ..Default::default()
    };
    let f = run(&edge, &coarse, &selected, &RefineOptions::default()).expect("fronto");
    let o = run(&edge, &coarse, &selected, &slanted).expect("slanted");
    assert_eq!(o.slanted, 0);
    assert_eq!(bits(&o.depth), bits(&f.depth));

    let s = tilted(60.0);
    // every other 8×8 block of coarse cells has no depth (NaN): no cell next to one fits
    let holes = Map2::from_fn(LW, LH, |c, r| {
        if (c / 8 + r / 8) % 2 == 0 {
            f32::NAN
        } else {
            quantize(*s.gt_low.get(c, r))
        }
    });
    let coarse = coarse_view(&s, holes);
    let selected: Vec<(u32, u32)> = (20..460u32)
        .step_by(4)
        .flat_map(|r| (20..620u32).step_by(4).map(move |c| (c, r)))
        .collect();
    let f = run(&s, &coarse, &selected, &RefineOptions::default()).expect("fronto");
    let o = run(&s, &coarse, &selected, &slanted).expect("slanted");
    assert!(o.slanted > 0);
    let cell = |(c, r): (u32, u32)| (c as usize * LW / W, r as usize * LH / H);
    let mut near_hole = 0;
    for (i, &p) in selected.iter().enumerate() {
        let (x, y) = cell(p);
        let hole = (x.saturating_sub(1)..(x + 2).min(LW))
            .any(|xx| (y.saturating_sub(1)..(y + 2).min(LH)).any(|yy| (xx / 8 + yy / 8) % 2 == 0));
        if hole {
            near_hole += 1;
            assert_eq!(o.depth[i].to_bits(), f.depth[i].to_bits(), "pixel {p:?}");
        }
    }
    assert!(near_hole > 1000, "{near_hole}");
    // NaN gradients cannot arise from finite depths; a plane seen beyond the grazing limit
    // (85°, the polish's) would fall back the same way: at 88° nothing is slanted
    let grazing = tilted(88.0);
    let coarse = coarse_view(&grazing, grazing.gt_low.map(|&z| quantize(z)));
    let selected = grid_in_range(&grazing, (6, 6));
    assert!(!selected.is_empty());
    let f = run(&grazing, &coarse, &selected, &RefineOptions::default()).expect("fronto");
    let o = run(&grazing, &coarse, &selected, &slanted).expect("slanted");
    assert_eq!(o.slanted, 0);
    assert_eq!(bits(&o.depth), bits(&f.depth));
}
