//! The scan loops: over validated raw records (the fast path) or entry by entry.
//!
//! Both compute `score = dot as f32 · entry scale · query scale` for every entry (in that
//! order, so every path rounds alike) and keep the best `K`, earlier entries first on ties.

use super::kernel::{Dots, BLOCK};
use super::window::WindowTest;
use super::{Match, TopK};
use crate::descriptor::Query;
use crate::table::{Gallery, Records};

/// The scan with kernel `dots`: over raw records where the gallery offers them.
#[inline(always)]
pub(super) fn scan_with<G: Gallery + ?Sized, D: Dots, const K: usize>(
    gallery: &G,
    query: &Query<'_>,
    window: Option<&WindowTest>,
    dots: &D,
) -> TopK<K> {
    match gallery.records() {
        Some(records) if records.len() == gallery.len() => {
            scan_records(&records, query.scale(), window, dots)
        }
        _ => scan_entries(gallery, query.scale(), window, dots),
    }
}

/// Entry by entry through [`Gallery::entry`] (tables without raw records).
#[inline(always)]
fn scan_entries<G: Gallery + ?Sized, D: Dots, const K: usize>(
    gallery: &G,
    q_scale: f32,
    window: Option<&WindowTest>,
    dots: &D,
) -> TopK<K> {
    let mut top: TopK<K> = heapless::Vec::new();
    for i in 0..gallery.len() {
        let Some(e) = gallery.entry(i) else { break };
        if let Some(w) = window {
            if !w.contains(e.position) {
                continue;
            }
        }
        let dot = dots.one(e.codes);
        let score = dot as f32 * e.scale * q_scale;
        if beats_kth(&top, score) {
            insert(&mut top, hit(i, &e, dot, score));
        }
    }
    top
}

/// Over raw records: no per-entry decoding; codes [`BLOCK`] at a time without a window.
/// Tile id and position are read only for the entries that enter the top-K.
#[inline(always)]
fn scan_records<D: Dots, const K: usize>(
    records: &Records<'_>,
    q_scale: f32,
    window: Option<&WindowTest>,
    dots: &D,
) -> TopK<K> {
    let mut top: TopK<K> = heapless::Vec::new();
    let n = records.len();
    if let Some(w) = window {
        for i in 0..n {
            let Some((lat, lon)) = records.position_e7(i) else {
                break;
            };
            if !w.contains_e7(lat, lon) {
                continue;
            }
            let Some((code, scale)) = records.code_scale(i) else {
                break;
            };
            offer(&mut top, records, i, dots.one(code), scale, q_scale);
        }
        return top;
    }
    let stride = records.stride();
    let mut dot = [0i32; BLOCK];
    let blocks = records.bytes().chunks_exact(BLOCK * stride);
    let mut score = [0f32; BLOCK];
    for b in 0..blocks.len() {
        let first = b * BLOCK;
        dots.block_scores(records, first, q_scale, &mut dot, &mut score);
        // The cheap test for the whole block first: whether any of its entries beats
        // the K-th score as it stands. Scores are finite (validated scales), so `-inf`
        // lets in every entry while the top is not full.
        let kth = kth_score(&top);
        if !score.iter().fold(false, |any, &s| any | (s > kth)) {
            continue;
        }
        for (k, (&s, &d)) in score.iter().zip(&dot).enumerate() {
            if beats_kth(&top, s) {
                enter(&mut top, records, first + k, d, s);
            }
        }
    }
    let first = n - blocks.remainder().len() / stride;
    for i in first..n {
        let Some((code, scale)) = records.code_scale(i) else {
            break;
        };
        offer(&mut top, records, i, dots.one(code), scale, q_scale);
    }
    top
}

/// The score an entry must beat to enter `top`: `-inf` while it is not full.
#[inline(always)]
fn kth_score<const K: usize>(top: &TopK<K>) -> f32 {
    match top.last() {
        Some(kth) if top.is_full() => kth.score,
        _ => f32::NEG_INFINITY,
    }
}

/// Whether `score` would enter `top`: the cheap test every entry pays.
#[inline(always)]
fn beats_kth<const K: usize>(top: &TopK<K>, score: f32) -> bool {
    !top.is_full() || top.last().is_some_and(|kth| score > kth.score)
}

/// Record `i` with its dot and scale: decoded and inserted only if it enters `top`.
#[inline(always)]
fn offer<const K: usize>(
    top: &mut TopK<K>,
    records: &Records<'_>,
    i: usize,
    dot: i32,
    scale: f32,
    q_scale: f32,
) {
    let score = dot as f32 * scale * q_scale;
    if beats_kth(top, score) {
        enter(top, records, i, dot, score);
    }
}

/// Record `i`, decoded, into `top`.
#[inline(always)]
fn enter<const K: usize>(top: &mut TopK<K>, records: &Records<'_>, i: usize, dot: i32, score: f32) {
    if let Some(e) = records.entry(i) {
        insert(top, hit(i, &e, dot, score));
    }
}

/// Entry `i` as a search hit.
#[inline(always)]
fn hit(i: usize, e: &crate::table::EntryRef<'_>, dot: i32, score: f32) -> Match {
    Match {
        index: i as u32,
        tile_id: e.tile_id,
        position: e.position,
        score,
        dot,
    }
}

/// Inserts `m` keeping `top` sorted by score (desc), earlier entries first on ties.
pub(super) fn insert<const K: usize>(top: &mut TopK<K>, m: Match) {
    if top.is_full() {
        match top.last() {
            // Strictly better only: an equal score never displaces an earlier entry.
            Some(last) if m.score > last.score => {
                top.pop();
            }
            _ => return,
        }
    }
    let at = top
        .iter()
        .position(|t| t.score < m.score)
        .unwrap_or(top.len());
    // Cannot fail: there is room (not full, or one was just popped).
    let _ = top.insert(at, m);
}
