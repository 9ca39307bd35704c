//! The core's metrics against the shared fixture (host-tests/fixtures/metrics.json),
//! computed by an independent Python transcription of DenseUAV's evaluation code.

use ceusp_edge::geo::{haversine_m, GeoPoint};
use ceusp_edge::metrics::{rank_outcome, sdm_at_k, Evaluator};
use serde::Deserialize;
use std::collections::{BTreeMap, HashSet};

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
    aggregate: Aggregate,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    query: [f64; 2],
    gallery: Vec<[f64; 2]>,
    ranking: Vec<u32>,
    good: Vec<u32>,
    junk: Vec<u32>,
    expected: Expected,
}

#[derive(Deserialize)]
struct Expected {
    ap: f64,
    first_good_rank: Option<usize>,
    sdm: BTreeMap<String, f64>,
    top1_error_m: f64,
}

#[derive(Deserialize)]
struct Aggregate {
    queries: u32,
    recall: BTreeMap<String, f64>,
    ap: f64,
    sdm: BTreeMap<String, f64>,
}

fn load() -> Fixture {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/metrics.json"
    ))
    .expect("fixture present");
    serde_json::from_str(&text).expect("fixture parses")
}

fn lonlat(p: [f64; 2]) -> GeoPoint {
    GeoPoint::from_degrees(p[1], p[0]).unwrap()
}

fn close(a: f64, b: f64, what: &str) {
    let tol = 1e-4 * b.abs().max(1e-12);
    assert!(
        (a - b).abs() <= tol.max(1e-15),
        "{what}: rust {a} vs reference {b}"
    );
}

#[test]
fn per_query_metrics_match_reference() {
    let fx = load();
    assert!(fx.cases.len() >= 20);
    for c in &fx.cases {
        let good: HashSet<u32> = c.good.iter().copied().collect();
        let junk: HashSet<u32> = c.junk.iter().copied().collect();
        let o = rank_outcome(&c.ranking, |g| good.contains(&g), |g| junk.contains(&g));
        assert_eq!(o.first_good_rank, c.expected.first_good_rank, "{}", c.name);
        close(
            o.average_precision,
            c.expected.ap,
            &format!("{} AP", c.name),
        );
        let q = lonlat(c.query);
        for (k, want) in &c.expected.sdm {
            let k: usize = k.parse().unwrap();
            let got = sdm_at_k(
                q,
                c.ranking.iter().map(|&g| lonlat(c.gallery[g as usize])),
                k,
            );
            close(got, *want, &format!("{} SDM@{k}", c.name));
        }
        let top1 = haversine_m(q, lonlat(c.gallery[c.ranking[0] as usize]));
        close(
            top1,
            c.expected.top1_error_m,
            &format!("{} top-1 error", c.name),
        );
    }
}

#[test]
fn aggregate_metrics_match_reference() {
    let fx = load();
    let mut ev: Evaluator<16> = Evaluator::new(40);
    for c in &fx.cases {
        let good: HashSet<u32> = c.good.iter().copied().collect();
        let junk: HashSet<u32> = c.junk.iter().copied().collect();
        let gallery = &c.gallery;
        ev.add_query(
            &c.ranking,
            |g| good.contains(&g),
            |g| junk.contains(&g),
            lonlat(c.query),
            |g| lonlat(gallery[g as usize]),
        );
    }
    let s = ev.summary();
    assert_eq!(s.queries(), fx.aggregate.queries);
    assert_eq!(
        s.skipped() as usize,
        fx.cases.len() - fx.aggregate.queries as usize
    );
    for (k, want) in &fx.aggregate.recall {
        close(
            s.recall_at(k.parse().unwrap()).unwrap(),
            *want,
            &format!("R@{k}"),
        );
    }
    close(s.ap(), fx.aggregate.ap, "mAP");
    for (k, want) in &fx.aggregate.sdm {
        close(
            s.sdm_at(k.parse().unwrap()).unwrap(),
            *want,
            &format!("SDM@{k}"),
        );
    }
}
