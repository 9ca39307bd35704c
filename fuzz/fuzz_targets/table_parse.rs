//! Any bytes → `TableView::parse`; whatever it accepts is searched (with and without a
//! window) and localized. Nothing may panic. Codec-2 (PcaInt8) tables also get a raw
//! descriptor through `prepare_query`, which projects it with the table's parameters.
//!
//! The first input byte picks whether the CRC is re-sealed before parsing, so the
//! fuzzer gets past the checksum to the field checks and the search. Whatever parses
//! gives finite scores: entry and query scales are bounded (`MAX_SCALE`), so a crafted
//! scale (3e38 with a valid CRC) is refused at parse time, not turned into `score inf`.
#![no_main]

use ceusp_edge::descriptor::{Query, MAX_SCALE};
use ceusp_edge::localize::Localizer;
use ceusp_edge::search::{prepare_query, top_k, GeoWindow, TopK};
use ceusp_edge::table::{format, Gallery, TableView};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let mut buf = rest.to_vec();
    if mode & 1 == 1 && buf.len() >= 4 {
        let n = buf.len() - 4;
        let crc = format::CRC.checksum(&buf[..n]);
        buf[n..].copy_from_slice(&crc.to_le_bytes());
    }
    let Ok(view) = TableView::parse(&buf) else { return };
    let codes: Vec<i8> = (0..view.code_len()).map(|i| (i as i8).wrapping_mul(mode as i8 | 1)).collect();
    let q = Query::new(&codes, (mode as f32 / 255.0) * MAX_SCALE).expect("scale within the bound");
    let w = GeoWindow { centre: view.meta().reference, radius_m: mode as f64 * 10.0 };
    for window in [None, Some(&w)] {
        let top: TopK<8> = top_k(&view, &q, window).expect("query length matches the table");
        assert!(top.iter().all(|m| m.score.is_finite()), "non-finite score from a parsed table");
        if let Ok(fix) = Localizer::default().fix(&top) {
            assert!(fix.score.is_finite() && fix.confidence.is_finite());
        }
    }
    for e in view.iter() {
        let _ = e.tile_id;
    }
    // A raw descriptor through the table's codec (projection for PcaInt8).
    let desc: Vec<f32> = (0..view.descriptor_dim()).map(|i| ((i as f32) * 0.37 + mode as f32).sin()).collect();
    let mut work = vec![0.0f32; view.code_len()];
    let mut codes = vec![0i8; view.code_len()];
    if let Ok(q) = prepare_query(&view, &desc, &mut work, &mut codes) {
        let top: TopK<8> = top_k(&view, &q, None).expect("prepared query matches the table");
        let _ = Localizer::default().fix(&top);
    }
});
