//! The flight-controller side of ceusp-edge: a Cortex-M4F that keeps the satellite
//! descriptor table in flash and answers query codes (from the companion computer's
//! encoder) with position fixes, over the framed serial protocol of
//! `ceusp_edge::protocol`.
//!
//! Boot: the table image (linked in from `CEUSP_TABLE`, 4-byte aligned) is parsed
//! zero-copy and fully checked (CRC, every field); a bad image is logged and the firmware
//! answers every query with `FixStatus::NoTable` instead of localizing.
//! Loop: bytes from the UART go through a `FrameDecoder`; malformed frames are counted
//! and dropped; each query gets exactly one `Fix` frame back.
#![no_std]
#![no_main]

mod board;

use ceusp_edge::descriptor::{dequantize_into, Query, CEUSP_DIM};
use ceusp_edge::localize::{LocalizeError, Localizer};
use ceusp_edge::protocol::{self, FixReport, FixStatus, FrameDecoder, Message, WireFix};
use ceusp_edge::search::{prepare_query, top_k, GeoWindow, SearchError};
use ceusp_edge::table::{Codec, Gallery, TableError, TableView};
use cortex_m_rt::entry;
use defmt::{error, info, warn};
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;
use embedded_io::{Read, Write};

#[cfg(feature = "rtt")]
use defmt_rtt as _;
#[cfg(feature = "qemu")]
use defmt_semihosting as _;
use panic_probe as _;

/// The table image, aligned so that records and codes are word-aligned in flash.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);
static TABLE: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/table.bin")));

/// Matches the localizer averages over.
const K: usize = 10;
/// Receive buffer: one full 2560-d query frame with a window.
const RX_LEN: usize = protocol::max_frame_len(protocol::max_query_packet_len(CEUSP_DIM));

/// Most code bytes of a compact (PCA) table whose queries the board projects itself
/// (pcaw64 … pcaw256); longer codes must arrive projected.
const MAX_PROJECTED: usize = 256;

/// A full descriptor's int8 code for a compact (PCA) table, projected here: decoded to
/// floats, then through the table's projection, as `prepare_query` does on the companion.
fn project_on_board<'b>(
    table: &TableView<'_>,
    query: &Query<'_>,
    codes: &'b mut [i8; MAX_PROJECTED],
) -> Result<Query<'b>, SearchError> {
    let mut descriptor = [0.0f32; CEUSP_DIM];
    let descriptor =
        descriptor
            .get_mut(..query.codes().len())
            .ok_or(SearchError::DescriptorMismatch {
                expected: CEUSP_DIM,
                found: query.codes().len(),
            })?;
    dequantize_into(query.codes(), query.scale(), descriptor).map_err(SearchError::Descriptor)?;
    let mut work = [0.0f32; MAX_PROJECTED];
    let found = MAX_PROJECTED;
    let codes = codes
        .get_mut(..table.code_len())
        .ok_or(SearchError::WorkTooSmall {
            needed: table.code_len(),
            found,
        })?;
    prepare_query(table, descriptor, &mut work, codes)
}

/// What to do after a frame, decided while the frame still borrows the decoder.
enum Action {
    Reply(u16, FixReport),
    Stats(u16),
    Reset,
    Nothing,
}

fn answer(
    table: &Result<TableView<'_>, TableError>,
    query: &Query<'_>,
    window: Option<&GeoWindow>,
) -> FixReport {
    let none = |status| FixReport { status, fix: None };
    let Ok(table) = table else {
        return none(FixStatus::NoTable);
    };
    let mut projected = [0i8; MAX_PROJECTED];
    let on_board;
    let query =
        if table.meta().codec == Codec::PcaInt8 && query.codes().len() == table.descriptor_dim() {
            match project_on_board(table, query, &mut projected) {
                Ok(q) => {
                    on_board = q;
                    &on_board
                }
                Err(_) => return none(FixStatus::BadQuery),
            }
        } else {
            query
        };
    match top_k::<_, K>(table, query, window) {
        Err(SearchError::DimensionMismatch { .. }) => none(FixStatus::DimensionMismatch),
        Err(SearchError::BadWindow) => none(FixStatus::BadQuery),
        // `SearchError` is non-exhaustive (query-preparation errors); none arise here.
        Err(_) => none(FixStatus::BadQuery),
        Ok(top) => match Localizer::default().fix(&top) {
            Ok(fix) => FixReport {
                status: FixStatus::Ok,
                fix: Some(WireFix::from(&fix)),
            },
            Err(LocalizeError::NoMatches) => none(FixStatus::NoMatches),
            Err(LocalizeError::BadParameter) => none(FixStatus::BadQuery),
            // Scores from a parsed table and a checked query are bounded (MAX_SCALE), so
            // this cannot arise here; reported as a bad query if it ever did.
            Err(LocalizeError::NonFiniteScore) => none(FixStatus::BadQuery),
        },
    }
}

#[entry]
fn main() -> ! {
    let board::Board {
        mut uart,
        mut led,
        mut clock,
    } = board::Board::take();
    let stack = board::StackProbe::paint();

    let start = clock.now();
    let table = TableView::parse_expecting(&TABLE.0, CEUSP_DIM);
    let boot_instructions = clock.instructions_since(start);
    match &table {
        Ok(t) => {
            info!(
                "table ok: {=usize} tiles, {=usize}-d, {=usize} bytes; checked in {=u64} instructions",
                t.len(),
                t.descriptor_dim(),
                t.image_len(),
                boot_instructions
            );
            let _ = led.set_high();
        }
        Err(e) => {
            error!("table rejected: {}; refusing to localize", e);
            for _ in 0..3 {
                let _ = led.set_high();
                clock.delay_ms(10);
                let _ = led.set_low();
                clock.delay_ms(10);
            }
        }
    }

    let mut rx = FrameDecoder::<RX_LEN>::new();
    let mut chunk = [0u8; 256];
    let mut tx = [0u8; 64];
    loop {
        let Ok(n) = uart.read(&mut chunk);
        for &byte in &chunk[..n] {
            let action = match rx.push(byte) {
                None => continue,
                Some(Err(e)) => {
                    warn!("dropped frame: {}", e);
                    Action::Nothing
                }
                Some(Ok(Message::Query { seq, query, window })) => {
                    let start = clock.now();
                    let report = answer(&table, &query, window.as_ref());
                    let cost = clock.instructions_since(start);
                    match report.fix {
                        Some(f) => info!(
                            "query {=u16}: tile {=u32} score {=f32} confidence {=f32}; {=u64} instructions",
                            seq, f.best_tile, f.score, f.confidence, cost
                        ),
                        None => info!("query {=u16}: {}; {=u64} instructions", seq, report.status, cost),
                    }
                    Action::Reply(seq, report)
                }
                Some(Ok(Message::StatsRequest { seq })) => Action::Stats(seq),
                Some(Ok(Message::Reset { .. })) => Action::Reset,
                // Fix and Stats frames travel the other way; ignore echoes.
                Some(Ok(_)) => Action::Nothing,
            };
            let frame = match action {
                Action::Reply(seq, report) => protocol::encode_fix(seq, &report, &mut tx),
                Action::Stats(seq) => protocol::encode_stats(seq, &rx.stats(), &mut tx),
                Action::Reset => {
                    let s = rx.stats();
                    info!(
                        "reset: {=u32} frames ok, {=u32} dropped; stack high-water {=usize} bytes",
                        s.frames_ok,
                        s.dropped(),
                        stack.used()
                    );
                    let _ = uart.flush();
                    board::exit(0)
                }
                Action::Nothing => continue,
            };
            match frame {
                Ok(len) => {
                    let _ = uart.write_all(&tx[..len]);
                }
                Err(e) => error!("cannot encode reply: {}", e),
            }
        }
    }
}
