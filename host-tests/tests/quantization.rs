//! Int8 codes against f32 cosine: top-1 agreement on random and on clustered galleries,
//! and the exactness of the search against a brute-force reference.
//!
//! Both data models mimic retrieval, where a query is a noisy view of one gallery item:
//! - *random*: gallery = i.i.d. Gaussian directions; query = an item + Gaussian noise;
//! - *clustered*: gallery = clusters of near-duplicates (like overlapping neighbour
//!   tiles, cosine ≈ 0.99 within a cluster); query = a member + noise. Harder: the
//!   runner-up is a close neighbour.
//!
//! (On pure noise — a query unrelated to every item — "the top-1" is a coin toss among
//! near-equal scores, and no quantizer agrees on it; that case has no meaning for
//! localization and is not tested.)

use ceusp_edge::descriptor::{cosine, QueryCode, CEUSP_DIM};
use ceusp_edge::geo::GeoPoint;
use ceusp_edge::search::{top_k, TopK};
use ceusp_edge::table::{Gallery, TableBuilder, TableMeta, TableView};
use proptest::prelude::*;

use host_tests::synth::{normal_vec, perturb, unit, Rng};

/// Share of queries whose int8 top-1 equals the f32-cosine top-1, and the median f32
/// margin between the best and second-best item (how hard the set is).
fn agreement<const D: usize>(gallery: &[Vec<f32>], queries: &[Vec<f32>]) -> (f64, f32) {
    let meta = TableMeta::new(GeoPoint::from_degrees(30.0, 120.0).unwrap());
    let mut b = TableBuilder::new(meta, D);
    for (i, g) in gallery.iter().enumerate() {
        b.push(i as u32, GeoPoint::from_degrees(30.0, 120.0).unwrap(), g)
            .unwrap();
    }
    let image = b.build().unwrap();
    let view = TableView::parse(&image).unwrap();
    let mut same = 0;
    let mut margins = Vec::new();
    for q in queries {
        let mut scored: Vec<(usize, f32)> = gallery
            .iter()
            .enumerate()
            .map(|(i, g)| (i, cosine(q, g).unwrap()))
            .collect();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        margins.push(scored[0].1 - scored[1].1);
        let f32_best = scored[0].0;
        let code = QueryCode::<D>::quantize(q).unwrap();
        let top: TopK<1> = top_k(&view, &code.as_query(), None).unwrap();
        same += (top[0].index as usize == f32_best) as usize;
    }
    margins.sort_by(f32::total_cmp);
    (
        same as f64 / queries.len() as f64,
        margins[margins.len() / 2],
    )
}

#[test]
fn top1_agreement_random_gallery_ceusp_dim() {
    let mut rng = Rng::from_state(1);
    let gallery: Vec<_> = (0..800)
        .map(|_| unit(normal_vec(&mut rng, CEUSP_DIM)))
        .collect();
    // σ = 8: a query's cosine to its source ≈ 0.12, to the others 0 ± 0.02, so the
    // runner-up (the max of 799 such) is within a few hundredths.
    let queries: Vec<_> = (0..400)
        .map(|i| perturb(&mut rng, &gallery[(i * 7) % 800], 8.0))
        .collect();
    let (a, margin) = agreement::<CEUSP_DIM>(&gallery, &queries);
    println!("random gallery, 2560-d: int8 top-1 agrees with f32 on {:.2}% of queries (median f32 margin {margin:.4})", a * 100.0);
    assert!(a >= 0.99, "{a}");
}

#[test]
fn top1_agreement_clustered_gallery() {
    const INTRA: f32 = 0.1;
    const QN: f32 = 0.8;
    let mut rng = Rng::from_state(2);
    let mut gallery = Vec::new();
    for _ in 0..100 {
        let centre = unit(normal_vec(&mut rng, CEUSP_DIM));
        for _ in 0..8 {
            gallery.push(perturb(&mut rng, &centre, INTRA));
        }
    }
    // Mates have cosine ≈ 0.99; the runner-up is a mate and the median f32 margin is
    // ≈ 0.006 (at INTRA = 0.05 it falls to 0.001 and agreement drops to ~94 %).
    let queries: Vec<_> = (0..400)
        .map(|i| perturb(&mut rng, &gallery[(i * 13) % 800], QN))
        .collect();
    let (a, margin) = agreement::<CEUSP_DIM>(&gallery, &queries);
    println!("clustered gallery, 2560-d: int8 top-1 agrees with f32 on {:.2}% of queries (median f32 margin {margin:.4})", a * 100.0);
    assert!(a >= 0.99, "{a}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Random and clustered galleries at small dimensions, any seed: ≥ 99 % agreement.
    #[test]
    fn top1_agreement_any_seed(seed in any::<u64>(), clustered in any::<bool>()) {
        let mut rng = Rng::from_state(seed);
        let gallery: Vec<_> = if clustered {
            (0..40).flat_map(|_| {
                let c = unit(normal_vec(&mut rng, 256));
                (0..5).map(|_| perturb(&mut rng, &c, 0.45)).collect::<Vec<_>>()
            }).collect()
        } else {
            (0..200).map(|_| unit(normal_vec(&mut rng, 256))).collect()
        };
        let queries: Vec<_> = (0..200).map(|i| perturb(&mut rng, &gallery[(i * 7) % 200], 0.4)).collect();
        let (a, _) = agreement::<256>(&gallery, &queries);
        prop_assert!(a >= 0.99, "agreement {}", a);
    }

    /// The search equals a brute-force sort by (score desc, index asc), with and without a window.
    #[test]
    fn top_k_matches_brute_force(seed in any::<u64>(), n in 1usize..60, radius in 0.0f64..400.0) {
        let mut rng = Rng::from_state(seed);
        let meta = TableMeta::new(GeoPoint::from_degrees(30.0, 120.0).unwrap());
        let mut b = TableBuilder::new(meta, 8);
        let mut pos = Vec::new();
        for i in 0..n {
            // Few distinct vectors, so exact ties are common.
            let v: Vec<f32> = (0..8).map(|j| ((i * 3 + j) % 4) as f32 - 1.5 + (rng.f64() < 0.3) as u8 as f32).collect();
            let v = if v.iter().all(|&x| x == 0.0) { vec![1.0; 8] } else { v };
            let p = GeoPoint::from_degrees(30.0 + rng.f64() * 0.005, 120.0 + rng.f64() * 0.005).unwrap();
            pos.push(p);
            b.push(i as u32, p, &v).unwrap();
        }
        let image = b.build().unwrap();
        let view = TableView::parse(&image).unwrap();
        let q = QueryCode::<8>::quantize(&normal_vec(&mut rng, 8)).unwrap();
        let centre = GeoPoint::from_degrees(30.0025, 120.0025).unwrap();
        for window in [None, Some(ceusp_edge::search::GeoWindow { centre, radius_m: radius })] {
            let got: TopK<7> = top_k(&view, &q.as_query(), window.as_ref()).unwrap();
            let mut all: Vec<(f32, usize)> = (0..n)
                .filter(|&i| window.is_none_or(|_| {
                    let l = ceusp_edge::geo::LocalFrame::new(centre).to_local(pos[i]);
                    (l.east_m * l.east_m + l.north_m * l.north_m).sqrt() <= radius
                }))
                .map(|i| {
                    let e = view.entry(i).unwrap();
                    let dot: i32 = e.codes.iter().zip(q.codes()).map(|(&a, &b)| a as i32 * b as i32).sum();
                    (dot as f32 * e.scale * q.scale(), i)
                })
                .collect();
            all.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = all.iter().take(7).map(|x| x.1).collect();
            let got_idx: Vec<usize> = got.iter().map(|m| m.index as usize).collect();
            prop_assert_eq!(got_idx, want);
        }
    }
}
