//! The fixture the firmware is built and tested with: a 2560-d table over a small area
//! and a recorded session of query frames — good ones, windowed ones, a wrong-dimension
//! one, and malformed frames. The `firmware-fixture` binary writes the table for the
//! firmware build; the QEMU test regenerates the same session from the same seed.

use ceusp_edge::descriptor::{QueryCode, CEUSP_DIM};
use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use ceusp_edge::protocol;
use ceusp_edge::search::GeoWindow;
use ceusp_edge::table::{TableBuilder, TableMeta};

use crate::synth::{DescriptorField, SplitMix};

/// Seed of the whole fixture.
pub const SEED: u64 = 0xF1_8877;
/// Tiles per side of the square gallery grid (25 m spacing).
pub const GRID: usize = 16;
/// Query frames in the session.
pub const QUERIES: usize = 48;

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

fn origin() -> GeoPoint {
    GeoPoint::from_degrees(30.3205, 120.3611).expect("constant in range")
}

/// The gallery table image (2560-d, GRID² tiles).
pub fn table_image() -> Vec<u8> {
    let mut rng = SplitMix(SEED);
    let field = DescriptorField::new(&mut rng, CEUSP_DIM, 60.0);
    let frame = LocalFrame::new(origin());
    let meta = TableMeta {
        created_unix_s: 1_765_500_000,
        ..TableMeta::new(origin())
    };
    let mut b = TableBuilder::new(meta, CEUSP_DIM);
    for i in 0..GRID {
        for j in 0..GRID {
            let p = grid_point(i, j);
            b.push((i * GRID + j) as u32 + 1000, frame.to_geo(p), &field.at(p))
                .expect("valid descriptor");
        }
    }
    b.build().expect("non-empty table")
}

fn grid_point(i: usize, j: usize) -> LocalPoint {
    let half = (GRID as f64 - 1.0) * 25.0 / 2.0;
    LocalPoint {
        east_m: i as f64 * 25.0 - half,
        north_m: j as f64 * 25.0 - half,
    }
}

/// The recorded session, in sending order.
pub fn session() -> Vec<SessionFrame> {
    let mut rng = SplitMix(SEED);
    let field = DescriptorField::new(&mut rng, CEUSP_DIM, 60.0);
    let mut rng = SplitMix(SEED ^ 0xABCD);
    let frame = LocalFrame::new(origin());
    let half = (GRID as f64 - 1.0) * 25.0 / 2.0;
    let mut out = Vec::new();
    let mut scratch = vec![0u8; protocol::max_query_packet_len(CEUSP_DIM)];
    let mut buf = vec![0u8; protocol::max_frame_len(scratch.len())];
    for q in 0..QUERIES {
        let truth = LocalPoint {
            east_m: (rng.uniform() * 2.0 - 1.0) * half,
            north_m: (rng.uniform() * 2.0 - 1.0) * half,
        };
        let d: Vec<f32> = field
            .at(truth)
            .iter()
            .map(|&x| x + 0.5 * rng.normal())
            .collect();
        let code = QueryCode::<CEUSP_DIM>::quantize(&d).expect("finite descriptor");
        let (codes, scale) = (code.codes().to_vec(), code.scale());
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
        let query = ceusp_edge::descriptor::Query::new(&codes, scale).expect("valid query");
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
fn malformed(good: &[u8], rng: &mut SplitMix) -> Vec<SessionFrame> {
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
