//! The fixture the firmware is built and tested with: a real table and real queries.
//!
//! `firmware-fixture` generates a small sim area (the bundled model's world, seed 1),
//! encodes its satellite tiles and drone frames with the bundled int8 model, and writes
//! the table exactly as `ceusp build-table` does (`eval::encode_items` +
//! `eval::build_table`, codec int8) plus the drone frames' query codes (`queries.bin`).
//! [`session`] turns those into the frames the host sends: good queries, windowed ones,
//! a window outside the area, a wrong-dimension one, and malformed frames.

use std::path::Path;

use ceusp_edge::descriptor::{Query, QueryCode, CEUSP_DIM};
use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use ceusp_edge::protocol;
use ceusp_edge::search::GeoWindow;

use crate::synth::Rng;

/// Seed of the session's windows and damaged frames.
pub const SEED: u64 = 0xF1_8877;
/// Query frames in the session.
pub const QUERIES: usize = 48;
/// Points per side of the compact table's 25 m grid (`table-pcaw64.bin`: 100² = 10,000
/// grid tiles beside the area's own, 6.25 km²).
pub const COMPACT_GRID: usize = 100;
/// Sim area of the fixture: training and test locations (6 tiles each in the gallery).
pub const AREA_LOCATIONS: (usize, usize) = (10, 30);

/// One drone frame's query code and where it was taken.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedQuery {
    /// The int8 code of the frame's descriptor.
    pub code: QueryCode<CEUSP_DIM>,
    /// The true position.
    pub truth: GeoPoint,
}

const RECORD_LEN: usize = 4 + CEUSP_DIM + 8;

/// `queries.bin`: per query `f32` scale, 2560 `i8` codes, `i32` lat·1e7, `i32` lon·1e7 (LE).
pub fn write_queries(path: &Path, queries: &[RecordedQuery]) -> std::io::Result<()> {
    let mut out = Vec::with_capacity(queries.len() * RECORD_LEN);
    for q in queries {
        out.extend_from_slice(&q.code.scale().to_le_bytes());
        out.extend(q.code.codes().iter().map(|&c| c as u8));
        out.extend_from_slice(&q.truth.lat_e7().to_le_bytes());
        out.extend_from_slice(&q.truth.lon_e7().to_le_bytes());
    }
    std::fs::write(path, out)
}

/// Reads `queries.bin` back.
pub fn read_queries(path: &Path) -> std::io::Result<Vec<RecordedQuery>> {
    let bytes = std::fs::read(path)?;
    let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_owned());
    if bytes.is_empty() || bytes.len() % RECORD_LEN != 0 {
        return Err(bad("queries.bin: not a whole number of records"));
    }
    bytes
        .chunks_exact(RECORD_LEN)
        .map(|r| {
            let f = |a: usize| [r[a], r[a + 1], r[a + 2], r[a + 3]];
            let scale = f32::from_le_bytes(f(0));
            let mut codes = [0i8; CEUSP_DIM];
            for (c, &b) in codes.iter_mut().zip(&r[4..4 + CEUSP_DIM]) {
                *c = b as i8;
            }
            let lat = i32::from_le_bytes(f(4 + CEUSP_DIM));
            let lon = i32::from_le_bytes(f(8 + CEUSP_DIM));
            Ok(RecordedQuery {
                code: QueryCode::from_parts(codes, scale).map_err(|e| bad(&e.to_string()))?,
                truth: GeoPoint::from_e7(lat, lon).map_err(|e| bad(&e.to_string()))?,
            })
        })
        .collect()
}

/// One frame the host sends, and what it is.
#[derive(Clone, Debug)]
pub enum SessionFrame {
    /// A query: its sequence number, the code (possibly of a wrong dimension), the window.
    Query {
        seq: u16,
        codes: Vec<i8>,
        scale: f32,
        window: Option<GeoWindow>,
        frame: Vec<u8>,
    },
    /// Bytes that must be dropped by the firmware without a reply.
    Malformed { frame: Vec<u8>, what: &'static str },
}

/// The recorded session, in sending order: the first [`QUERIES`] recorded queries
/// (cycled if fewer), around `reference` (the table's).
pub fn session(recorded: &[RecordedQuery], reference: GeoPoint) -> Vec<SessionFrame> {
    let mut rng = Rng::from_state(SEED ^ 0xABCD);
    let frame = LocalFrame::new(reference);
    let mut out = Vec::new();
    let mut scratch = vec![0u8; protocol::max_query_packet_len(CEUSP_DIM)];
    let mut buf = vec![0u8; protocol::max_frame_len(scratch.len())];
    for q in 0..QUERIES.min(recorded.len() * 4) {
        let r = &recorded[q % recorded.len()];
        let truth = frame.to_local(r.truth);
        let (codes, scale) = (r.code.codes().to_vec(), r.code.scale());
        // Every 4th query carries a window around a point near the truth; one window
        // lies outside the area (no tile: NoMatches); one query has a 512-d code.
        let window = match q % 4 {
            0 if q == 8 => Some(GeoWindow {
                centre: frame.to_geo(LocalPoint {
                    east_m: 5000.0,
                    north_m: 0.0,
                }),
                radius_m: 50.0,
            }),
            0 => Some(GeoWindow {
                centre: frame.to_geo(LocalPoint {
                    east_m: truth.east_m + 20.0,
                    north_m: truth.north_m - 10.0,
                }),
                radius_m: 120.0,
            }),
            _ => None,
        };
        let codes = if q == 13 {
            codes[..512].to_vec()
        } else {
            codes
        };
        let seq = q as u16;
        let query = Query::new(&codes, scale).expect("valid query");
        let n = protocol::encode_query(seq, &query, window.as_ref(), &mut scratch, &mut buf)
            .expect("buffer sized");
        let frame_bytes = buf[..n].to_vec();
        if q % 10 == 5 {
            out.extend(malformed(&frame_bytes, &mut rng));
        }
        out.push(SessionFrame::Query {
            seq,
            codes,
            scale,
            window,
            frame: frame_bytes,
        });
    }
    out
}

/// Damaged copies of a good frame, and raw garbage.
fn malformed(good: &[u8], rng: &mut Rng) -> Vec<SessionFrame> {
    let mut flipped = good.to_vec();
    let at = 10 + (rng.next_u64() as usize % (good.len() - 20));
    flipped[at] ^= 0x40;
    if flipped[at] == 0 {
        flipped[at] = 0x7F;
    }
    let truncated = [&good[..good.len() / 2], &[0u8][..]].concat();
    let mut overlong = vec![0x5A; 6000];
    overlong.push(0);
    vec![
        SessionFrame::Malformed {
            frame: flipped,
            what: "bit flip (CRC)",
        },
        SessionFrame::Malformed {
            frame: truncated,
            what: "truncated",
        },
        SessionFrame::Malformed {
            frame: overlong,
            what: "over-long",
        },
        SessionFrame::Malformed {
            frame: vec![3, 0xFF, 0xFF, 0],
            what: "bad COBS",
        },
    ]
}
