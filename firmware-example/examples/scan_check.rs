//! The table scan's Cortex-M kernel (SXTB16 + SMLAD) against the portable dot product,
//! on the target itself: code lengths around its 32-byte step and word boundaries,
//! extreme codes (-128 · -128), odd entry counts, RamTables and flash images placed
//! word-aligned and not (the kernel's portable fallback), with and without a window.
//! Exits 0 when every match holds the reference's dot and score in the reference order.
//!
//!   CEUSP_TABLE=any-table.bin cargo run --release --example scan_check   # under QEMU
#![no_std]
#![no_main]

use ceusp_edge::descriptor::{dot_i8, Query, MAX_SCALE};
use ceusp_edge::geo::GeoPoint;
use ceusp_edge::search::{top_k, GeoWindow, TopK};
use ceusp_edge::table::{format, RamTable, TableMeta, TableView};
use cortex_m_rt::entry;
use defmt::{error, info};

#[cfg(feature = "rtt")]
use defmt_rtt as _;
#[cfg(feature = "qemu")]
use defmt_semihosting as _;
use panic_probe as _;

/// xorshift32: a code byte, extremes over-represented.
struct Rng(u32);

impl Rng {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        self.0
    }
    fn code(&mut self) -> i8 {
        match self.next() % 8 {
            0 => -128,
            1 => 127,
            _ => self.next() as i8,
        }
    }
}

/// Room for the largest image below (3 entries of 2560-byte codes: 7,828 bytes).
const BUF: usize = 16 * 1024;

/// Checks `top` (every entry of `table`, best first) against the portable dot product.
fn holds(
    top: &[ceusp_edge::search::Match],
    codes: &[[i8; 2560]],
    d: usize,
    q: &Query<'_>,
    scales: &[f32],
) -> bool {
    let mut prev: Option<(f32, u32)> = None;
    for m in top {
        let i = m.index as usize;
        let want = dot_i8(q.codes(), &codes[i][..d]).unwrap_or(i32::MIN);
        let score = want as f32 * scales[i] * q.scale();
        if m.dot != want || m.score.to_bits() != score.to_bits() {
            error!(
                "D {=usize}: entry {=usize} dot {=i32}, reference {=i32}",
                d, i, m.dot, want
            );
            return false;
        }
        if let Some((s, j)) = prev {
            if s < m.score || (s == m.score && j > m.index) {
                error!("D {=usize}: order broken at entry {=usize}", d, i);
                return false;
            }
        }
        prev = Some((m.score, m.index));
    }
    true
}

/// One table of `n` entries of `D`-byte codes: the RamTable, its image word-aligned and
/// its image one byte off, all scanned completely, with and without a window.
fn check<const N: usize, const D: usize>(rng: &mut Rng, extreme: Option<(i8, i8)>) -> bool {
    static mut CODES: [[i8; 2560]; 40] = [[0; 2560]; 40];
    static mut ALIGNED: [u32; BUF / 4] = [0; BUF / 4];
    static mut ODD: [u8; BUF + 1] = [0; BUF + 1];
    // SAFETY: single-threaded, no interrupts touch these; one `check` at a time.
    #[allow(static_mut_refs)]
    let (codes, aligned, odd) = unsafe { (&mut CODES, &mut ALIGNED, &mut ODD) };
    let origin = GeoPoint::from_e7(300_000_000, 1_200_000_000).unwrap();
    let mut t: RamTable<N, D> = RamTable::new(TableMeta::new(origin));
    let mut scales = [0f32; 40];
    for i in 0..N {
        for c in codes[i][..D].iter_mut() {
            *c = match extreme {
                Some((_, e)) => e,
                None => rng.code(),
            };
        }
        scales[i] = if i % 3 == 0 {
            MAX_SCALE
        } else {
            (rng.next() % 1000) as f32 * MAX_SCALE / 1000.0
        };
        let p = GeoPoint::from_e7(300_000_000 + (i as i32 % 7) * 2000, 1_200_000_000).unwrap();
        let code = Query::new(&codes[i][..D], scales[i]).unwrap();
        t.insert_code(i as u32, p, &code).unwrap();
    }
    let mut qc = [0i8; D];
    for c in qc.iter_mut() {
        *c = match extreme {
            Some((q, _)) => q,
            None => rng.code(),
        };
    }
    let q = Query::new(&qc, MAX_SCALE / 2.0).unwrap();
    let len = format::image_len(0, format::entry_stride(D), N).unwrap();
    let bytes: &mut [u8] = bytemuck_bytes(aligned);
    t.write_to(&mut bytes[..len]).unwrap();
    odd[1..=len].copy_from_slice(&bytes[..len]);
    let view = TableView::parse(&bytes[..len]).unwrap();
    let off = TableView::parse(&odd[1..=len]).unwrap();
    let window = GeoWindow {
        centre: origin,
        radius_m: 500.0,
    };
    for w in [None, Some(&window)] {
        let a: TopK<N> = top_k(&t, &q, w).unwrap();
        let b: TopK<N> = top_k(&view, &q, w).unwrap();
        let c: TopK<N> = top_k(&off, &q, w).unwrap();
        if !holds(&a, &codes[..], D, &q, &scales) || a != b || a != c {
            error!(
                "D {=usize}, {=usize} entries: kernel and reference disagree",
                D, N
            );
            return false;
        }
        if w.is_none() && a.len() != N {
            return false;
        }
    }
    true
}

fn bytemuck_bytes(words: &mut [u32; BUF / 4]) -> &mut [u8] {
    // SAFETY: u32 has no padding and any bytes are a valid u8; the length is exact.
    unsafe { core::slice::from_raw_parts_mut(words.as_mut_ptr().cast::<u8>(), BUF) }
}

#[entry]
fn main() -> ! {
    let mut rng = Rng(0x2545_f491);
    let mut ok = true;
    for _ in 0..3 {
        ok &= check::<9, 1>(&mut rng, None);
        ok &= check::<8, 4>(&mut rng, None);
        ok &= check::<17, 31>(&mut rng, None);
        ok &= check::<17, 32>(&mut rng, None);
        ok &= check::<17, 33>(&mut rng, None);
        ok &= check::<40, 64>(&mut rng, None);
        ok &= check::<23, 65>(&mut rng, None);
        ok &= check::<11, 100>(&mut rng, None);
        ok &= check::<13, 300>(&mut rng, None);
        ok &= check::<3, 2560>(&mut rng, None);
    }
    for e in [(-128, -128), (-128, 127), (127, 127)] {
        ok &= check::<5, 32>(&mut rng, Some(e));
        ok &= check::<5, 300>(&mut rng, Some(e));
        ok &= check::<3, 2560>(&mut rng, Some(e));
    }
    if ok {
        info!("scan_check: every kernel result equals the reference");
    }
    semihosting::process::exit(if ok { 0 } else { 1 })
}
