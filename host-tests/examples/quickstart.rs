//! The core end to end, without an encoder: a synthetic "descriptor field" over a 2 km
//! square stands in for the CEUSP encoder (neighbouring places get similar descriptors,
//! as overlapping satellite tiles do), so the table, search, localizer and metrics can be
//! seen working together.
//!
//! `cargo run --release -p host-tests --example quickstart`

use ceusp_edge::descriptor::QueryCode;
use ceusp_edge::geo::{haversine_m, GeoPoint, LocalFrame, LocalPoint};
use ceusp_edge::localize::Localizer;
use ceusp_edge::metrics::Evaluator;
use ceusp_edge::search::{top_k, TopK};
use ceusp_edge::table::{Gallery, TableBuilder, TableMeta, TableView};
use host_tests::synth::{normal, DescriptorField, Rng};

const DIM: usize = 256;
const SPACING_M: f64 = 25.0;
const AREA_M: f64 = 2000.0;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut rng = Rng::from_state(2026);
    let origin = GeoPoint::from_degrees(30.32, 120.36)?;
    let frame = LocalFrame::new(origin);
    let field = DescriptorField::new(&mut rng, DIM, 60.0);

    // 1. Gallery: one tile every 25 m over the square → a flash image.
    let mut builder = TableBuilder::new(TableMeta::new(origin), DIM);
    let n_side = (AREA_M / SPACING_M) as usize;
    let mut positions = Vec::new();
    for i in 0..n_side {
        for j in 0..n_side {
            let p = LocalPoint {
                east_m: i as f64 * SPACING_M - AREA_M / 2.0,
                north_m: j as f64 * SPACING_M - AREA_M / 2.0,
            };
            let g = frame.to_geo(p);
            builder.push(positions.len() as u32, g, &field.at(p))?;
            positions.push(g);
        }
    }
    let image = builder.build()?;
    let table = TableView::parse(&image)?;
    println!(
        "table: {} tiles × {} B/tile = {:.1} KiB (header 96 B, CRC ok)",
        table.len(),
        ceusp_edge::table::format::entry_stride(DIM),
        image.len() as f64 / 1024.0
    );

    // 2. Queries: random places, descriptor corrupted by "appearance change" noise.
    let localizer = Localizer {
        cluster_radius_m: 40.0,
        ..Localizer::default()
    };
    let mut ev: Evaluator<16> = Evaluator::new(table.len());
    let (mut tile_err, mut fix_err) = (Vec::new(), Vec::new());
    for q in 0..500 {
        let truth = LocalPoint {
            east_m: (rng.f64() - 0.5) * (AREA_M - 50.0),
            north_m: (rng.f64() - 0.5) * (AREA_M - 50.0),
        };
        let truth_geo = frame.to_geo(truth);
        let d: Vec<f32> = field
            .at(truth)
            .iter()
            .map(|&x| x + 0.6 * normal(&mut rng))
            .collect();
        let code = QueryCode::<DIM>::quantize(&d)?;
        let top: TopK<16> = top_k(&table, &code.as_query(), None)?;
        let fix = localizer.fix(&top)?;
        // "Good" tiles: those whose centre is within half a spacing of the truth on both axes.
        let ranking: Vec<u32> = top.iter().map(|m| m.index).collect();
        let good = |g: u32| {
            let l = frame.to_local(positions[g as usize]);
            (l.east_m - truth.east_m).abs() <= SPACING_M / 2.0
                && (l.north_m - truth.north_m).abs() <= SPACING_M / 2.0
        };
        ev.add_query(
            &ranking,
            good,
            |_| false,
            truth_geo,
            |g| positions[g as usize],
        );
        tile_err.push(haversine_m(fix.best_position, truth_geo));
        fix_err.push(haversine_m(fix.position, truth_geo));
        if q < 3 {
            println!(
                "query {q}: truth {truth_geo}  fix {}  error {:.1} m (best tile {} at {:.1} m, confidence {:.3}, {} tiles averaged)",
                fix.position, fix_err[q], fix.best_tile, tile_err[q], fix.confidence, fix.support
            );
        }
    }
    let s = ev.summary();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "500 queries: R@1 {:.1}%  R@5 {:.1}%  SDM@1 {:.3}  MA@20m {:.1}%  median error: best tile {:.1} m, fix {:.1} m",
        100.0 * s.recall_at(1).unwrap_or(0.0),
        100.0 * s.recall_at(5).unwrap_or(0.0),
        s.sdm_at(1).unwrap_or(0.0),
        100.0 * s.ma_at(20.0).unwrap_or(0.0),
        median(&mut tile_err),
        median(&mut fix_err)
    );
    Ok(())
}
