//! Any bytes → `TableView::parse`; whatever it accepts is searched (with and without a
//! window) and localized. Nothing may panic.
//!
//! The first input byte picks whether the CRC is re-sealed before parsing, so the
//! fuzzer gets past the checksum to the field checks and the search.
#![no_main]

use ceusp_edge::descriptor::Query;
use ceusp_edge::localize::Localizer;
use ceusp_edge::search::{top_k, GeoWindow, TopK};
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
    let Ok(q) = Query::new(&codes, (mode as f32) * 1e-3) else { return };
    let w = GeoWindow { centre: view.meta().reference, radius_m: mode as f64 * 10.0 };
    for window in [None, Some(&w)] {
        let top: TopK<8> = top_k(&view, &q, window).expect("query length matches the table");
        let _ = Localizer::default().fix(&top);
    }
    for e in view.iter() {
        let _ = e.tile_id;
    }
});
