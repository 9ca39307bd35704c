//! The serial link between the companion computer (which runs the encoder) and the
//! flight controller (which holds the table): query codes in, fixes out.
//!
//! ## Framing
//! Each message is a *packet* — `kind: u8`, `seq: u16`, payload, `crc: u32` — encoded
//! with COBS (no zero bytes inside) and terminated by one `0x00`. A receiver resyncs on
//! the next zero after any error, so a corrupt or truncated frame costs that frame only.
//! The CRC is the table's CRC-32/ISO-HDLC (zlib's `crc32`) over `kind ‖ seq ‖ payload`.
//! All integers little-endian, `f32` IEEE-754.
//!
//! ## Packets
//! | kind | name | payload |
//! |---|---|---|
//! | `0x01` | [`Message::Query`] | `code_len: u16`, `flags: u8` (bit 0: window present), `0: u8`, `scale: f32`, [window: `lat_e7: i32`, `lon_e7: i32`, `radius_m: f32`], `code: [i8; code_len]` |
//! | `0x02` | [`Message::StatsRequest`] | empty |
//! | `0x03` | [`Message::Reset`] | empty (the controller resets; under QEMU it exits) |
//! | `0x81` | [`Message::Fix`] | `status: u8`, `support: u8`, `0: u16`, `lat_e7: i32`, `lon_e7: i32`, `best_tile: u32`, `score: f32`, `confidence: f32` |
//! | `0x82` | [`Message::Stats`] | `frames_ok: u32`, `crc_errors: u32`, `framing_errors: u32`, `overflows: u32`, `bad_packets: u32` |
//!
//! A `Fix` answers the `Query` with the same `seq`. Its `status` says whether it holds a
//! position ([`FixStatus`]); when it does not, the position fields are zero.

use core::fmt;

use crate::descriptor::{Query, MAX_DIM};
use crate::geo::GeoPoint;
use crate::localize::Fix;
use crate::search::GeoWindow;

/// Packet kind bytes.
pub mod kind {
    /// Companion → controller: a query code.
    pub const QUERY: u8 = 0x01;
    /// Companion → controller: ask for link counters.
    pub const STATS_REQUEST: u8 = 0x02;
    /// Companion → controller: reset (the QEMU test ends the run with it).
    pub const RESET: u8 = 0x03;
    /// Controller → companion: the answer to a query.
    pub const FIX: u8 = 0x81;
    /// Controller → companion: link counters.
    pub const STATS: u8 = 0x82;
}

/// Bytes of `kind` + `seq`.
const HEAD: usize = 3;
/// Bytes of the trailing CRC.
const CRC_LEN: usize = 4;
const QUERY_FIXED: usize = 8;
const WINDOW_LEN: usize = 12;
const FIX_LEN: usize = 24;
const STATS_LEN: usize = 20;

/// Largest packet (before COBS) for a query of `code_len` bytes with a window.
pub const fn max_query_packet_len(code_len: usize) -> usize {
    HEAD + QUERY_FIXED + WINDOW_LEN + code_len + CRC_LEN
}

/// Largest frame on the wire (COBS overhead and the delimiter included) for a packet of
/// `packet_len` bytes: what a receive buffer must hold.
pub const fn max_frame_len(packet_len: usize) -> usize {
    packet_len + packet_len / 254 + 2
}

/// What a `Fix` packet says about the query it answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum FixStatus {
    /// A position fix.
    Ok = 0,
    /// No tile to match (empty window).
    NoMatches = 1,
    /// The query's code length differs from the table's.
    DimensionMismatch = 2,
    /// The controller has no valid table and refuses to localize.
    NoTable = 3,
    /// The query was well-formed but its window or parameters were invalid.
    BadQuery = 4,
}

impl FixStatus {
    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => FixStatus::Ok,
            1 => FixStatus::NoMatches,
            2 => FixStatus::DimensionMismatch,
            3 => FixStatus::NoTable,
            4 => FixStatus::BadQuery,
            _ => return None,
        })
    }
}

/// The answer to one query.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FixReport {
    /// Whether `fix` holds a position.
    pub status: FixStatus,
    /// The fix (meaningful only when `status` is `Ok`).
    pub fix: Option<WireFix>,
}

/// The fields of a [`Fix`] that travel on the link.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct WireFix {
    /// Estimated position.
    pub position: GeoPoint,
    /// Best tile id.
    pub best_tile: u32,
    /// Best score.
    pub score: f32,
    /// Confidence (margin).
    pub confidence: f32,
    /// Matches averaged.
    pub support: u8,
}

impl From<&Fix> for WireFix {
    fn from(f: &Fix) -> Self {
        WireFix {
            position: f.position,
            best_tile: f.best_tile,
            score: f.score,
            confidence: f.confidence,
            support: f.support,
        }
    }
}

/// Link counters a controller keeps (and reports with [`Message::Stats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LinkStats {
    /// Frames decoded and accepted.
    pub frames_ok: u32,
    /// Frames whose CRC did not match.
    pub crc_errors: u32,
    /// Frames that were not valid COBS, or too short to hold a packet.
    pub framing_errors: u32,
    /// Frames longer than the receive buffer (dropped up to the next delimiter).
    pub overflows: u32,
    /// Frames with a good CRC but an unknown kind or an inconsistent payload.
    pub bad_packets: u32,
}

impl LinkStats {
    /// Frames dropped for any reason.
    pub fn dropped(&self) -> u32 {
        self.crc_errors
            .saturating_add(self.framing_errors)
            .saturating_add(self.overflows)
            .saturating_add(self.bad_packets)
    }
}

/// A decoded packet, borrowing from the receive buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message<'a> {
    /// A query code, optionally restricted to a window.
    Query {
        /// Sequence number, echoed by the fix.
        seq: u16,
        /// The code.
        query: Query<'a>,
        /// Optional search window.
        window: Option<GeoWindow>,
    },
    /// A request for [`LinkStats`].
    StatsRequest {
        /// Sequence number.
        seq: u16,
    },
    /// A request to reset the controller.
    Reset {
        /// Sequence number.
        seq: u16,
    },
    /// The answer to query `seq`.
    Fix {
        /// Sequence number of the query.
        seq: u16,
        /// The answer.
        report: FixReport,
    },
    /// Link counters.
    Stats {
        /// Sequence number of the request.
        seq: u16,
        /// The counters.
        stats: LinkStats,
    },
}

/// Why a frame was rejected (receive side) or could not be written (send side).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FrameError {
    /// The frame did not fit the receive buffer.
    Overflow,
    /// Not valid COBS, or shorter than a packet's header and CRC.
    Framing,
    /// CRC mismatch.
    Crc,
    /// Unknown packet kind.
    UnknownKind(u8),
    /// A payload whose length or fields are inconsistent.
    BadPayload,
    /// The output buffer is too small for the frame.
    BufferTooSmall,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Overflow => f.write_str("frame longer than the receive buffer"),
            FrameError::Framing => f.write_str("malformed COBS frame"),
            FrameError::Crc => f.write_str("frame CRC mismatch"),
            FrameError::UnknownKind(k) => write!(f, "unknown packet kind {k:#04x}"),
            FrameError::BadPayload => f.write_str("inconsistent packet payload"),
            FrameError::BufferTooSmall => f.write_str("output buffer too small for the frame"),
        }
    }
}

impl core::error::Error for FrameError {}

impl crate::Error for FrameError {
    fn kind(&self) -> crate::ErrorKind {
        match self {
            FrameError::Overflow | FrameError::BufferTooSmall => crate::ErrorKind::Capacity,
            FrameError::UnknownKind(_) => crate::ErrorKind::Unsupported,
            _ => crate::ErrorKind::Corrupt,
        }
    }
}

use crate::table::format::read_u32 as le32;

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(le32(b, at))
}

/// Parses one COBS-decoded packet (CRC included).
pub fn parse_packet(p: &[u8]) -> Result<Message<'_>, FrameError> {
    if p.len() < HEAD + CRC_LEN {
        return Err(FrameError::Framing);
    }
    let body_len = p.len() - CRC_LEN;
    if crate::table::format::CRC.checksum(&p[..body_len]) != le32(p, body_len) {
        return Err(FrameError::Crc);
    }
    let seq = u16::from_le_bytes([p[1], p[2]]);
    let pl = &p[HEAD..body_len];
    match p[0] {
        kind::QUERY => {
            if pl.len() < QUERY_FIXED {
                return Err(FrameError::BadPayload);
            }
            let code_len = u16::from_le_bytes([pl[0], pl[1]]) as usize;
            let flags = pl[2];
            if flags & !1 != 0 || pl[3] != 0 {
                return Err(FrameError::BadPayload);
            }
            let scale = f32_at(pl, 4);
            let (window, codes_at) = if flags & 1 == 1 {
                let w = pl
                    .get(QUERY_FIXED..QUERY_FIXED + WINDOW_LEN)
                    .ok_or(FrameError::BadPayload)?;
                let centre = GeoPoint::from_e7(le32(w, 0) as i32, le32(w, 4) as i32)
                    .map_err(|_| FrameError::BadPayload)?;
                let radius = f32_at(w, 8);
                if !radius.is_finite() || radius < 0.0 {
                    return Err(FrameError::BadPayload);
                }
                (
                    Some(GeoWindow {
                        centre,
                        radius_m: radius as f64,
                    }),
                    QUERY_FIXED + WINDOW_LEN,
                )
            } else {
                (None, QUERY_FIXED)
            };
            let codes = pl.get(codes_at..).ok_or(FrameError::BadPayload)?;
            if codes.len() != code_len || code_len == 0 || code_len > MAX_DIM {
                return Err(FrameError::BadPayload);
            }
            let query = Query::new(bytemuck::cast_slice(codes), scale)
                .map_err(|_| FrameError::BadPayload)?;
            Ok(Message::Query { seq, query, window })
        }
        kind::STATS_REQUEST if pl.is_empty() => Ok(Message::StatsRequest { seq }),
        kind::RESET if pl.is_empty() => Ok(Message::Reset { seq }),
        kind::FIX if pl.len() == FIX_LEN => {
            let status = FixStatus::from_u8(pl[0]).ok_or(FrameError::BadPayload)?;
            let fix = if status == FixStatus::Ok {
                let position = GeoPoint::from_e7(le32(pl, 4) as i32, le32(pl, 8) as i32)
                    .map_err(|_| FrameError::BadPayload)?;
                Some(WireFix {
                    position,
                    best_tile: le32(pl, 12),
                    score: f32_at(pl, 16),
                    confidence: f32_at(pl, 20),
                    support: pl[1],
                })
            } else {
                None
            };
            Ok(Message::Fix {
                seq,
                report: FixReport { status, fix },
            })
        }
        kind::STATS if pl.len() == STATS_LEN => Ok(Message::Stats {
            seq,
            stats: LinkStats {
                frames_ok: le32(pl, 0),
                crc_errors: le32(pl, 4),
                framing_errors: le32(pl, 8),
                overflows: le32(pl, 12),
                bad_packets: le32(pl, 16),
            },
        }),
        kind::STATS_REQUEST | kind::RESET | kind::FIX | kind::STATS => Err(FrameError::BadPayload),
        k => Err(FrameError::UnknownKind(k)),
    }
}

/// Builds packets in a caller-provided scratch buffer and frames them into `out`.
struct PacketWriter<'s> {
    buf: &'s mut [u8],
    len: usize,
}

impl<'s> PacketWriter<'s> {
    fn new(buf: &'s mut [u8], kind: u8, seq: u16) -> Result<Self, FrameError> {
        let mut w = PacketWriter { buf, len: 0 };
        w.put(&[kind])?;
        w.put(&seq.to_le_bytes())?;
        Ok(w)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), FrameError> {
        let end = self.len + bytes.len();
        self.buf
            .get_mut(self.len..end)
            .ok_or(FrameError::BufferTooSmall)?
            .copy_from_slice(bytes);
        self.len = end;
        Ok(())
    }

    /// Appends the CRC, COBS-encodes into `out` and appends the delimiter.
    fn finish(mut self, out: &mut [u8]) -> Result<usize, FrameError> {
        let crc = crate::table::format::CRC.checksum(&self.buf[..self.len]);
        self.put(&crc.to_le_bytes())?;
        if out.len() < max_frame_len(self.len) {
            return Err(FrameError::BufferTooSmall);
        }
        let n =
            cobs::try_encode(&self.buf[..self.len], out).map_err(|_| FrameError::BufferTooSmall)?;
        *out.get_mut(n).ok_or(FrameError::BufferTooSmall)? = 0;
        Ok(n + 1)
    }
}

/// Writes a framed `Query` into `out` (using `scratch` for the packet); returns the
/// frame length. `scratch` needs [`max_query_packet_len`] bytes.
pub fn encode_query(
    seq: u16,
    query: &Query<'_>,
    window: Option<&GeoWindow>,
    scratch: &mut [u8],
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let codes = query.codes();
    let mut w = PacketWriter::new(scratch, kind::QUERY, seq)?;
    w.put(&(codes.len() as u16).to_le_bytes())?;
    w.put(&[window.is_some() as u8, 0])?;
    w.put(&query.scale().to_le_bytes())?;
    if let Some(win) = window {
        w.put(&win.centre.lat_e7().to_le_bytes())?;
        w.put(&win.centre.lon_e7().to_le_bytes())?;
        w.put(&(win.radius_m as f32).to_le_bytes())?;
    }
    w.put(bytemuck::cast_slice(codes))?;
    w.finish(out)
}

/// Writes a framed `Fix` into `out`; returns the frame length.
pub fn encode_fix(seq: u16, report: &FixReport, out: &mut [u8]) -> Result<usize, FrameError> {
    let mut scratch = [0u8; HEAD + FIX_LEN + CRC_LEN];
    let mut w = PacketWriter::new(&mut scratch, kind::FIX, seq)?;
    let f = report.fix.filter(|_| report.status == FixStatus::Ok);
    w.put(&[report.status as u8, f.map_or(0, |f| f.support), 0, 0])?;
    w.put(&f.map_or(0, |f| f.position.lat_e7()).to_le_bytes())?;
    w.put(&f.map_or(0, |f| f.position.lon_e7()).to_le_bytes())?;
    w.put(&f.map_or(0, |f| f.best_tile).to_le_bytes())?;
    w.put(&f.map_or(0.0, |f| f.score).to_le_bytes())?;
    w.put(&f.map_or(0.0, |f| f.confidence).to_le_bytes())?;
    w.finish(out)
}

/// Writes a framed `StatsRequest` into `out`.
pub fn encode_stats_request(seq: u16, out: &mut [u8]) -> Result<usize, FrameError> {
    let mut scratch = [0u8; HEAD + CRC_LEN];
    PacketWriter::new(&mut scratch, kind::STATS_REQUEST, seq)?.finish(out)
}

/// Writes a framed `Reset` into `out`.
pub fn encode_reset(seq: u16, out: &mut [u8]) -> Result<usize, FrameError> {
    let mut scratch = [0u8; HEAD + CRC_LEN];
    PacketWriter::new(&mut scratch, kind::RESET, seq)?.finish(out)
}

/// Writes a framed `Stats` into `out`.
pub fn encode_stats(seq: u16, s: &LinkStats, out: &mut [u8]) -> Result<usize, FrameError> {
    let mut scratch = [0u8; HEAD + STATS_LEN + CRC_LEN];
    let mut w = PacketWriter::new(&mut scratch, kind::STATS, seq)?;
    for v in [
        s.frames_ok,
        s.crc_errors,
        s.framing_errors,
        s.overflows,
        s.bad_packets,
    ] {
        w.put(&v.to_le_bytes())?;
    }
    w.finish(out)
}

/// A streaming receiver: feed it bytes as they arrive, get messages out.
///
/// Holds one frame of up to `N` bytes (size it with [`max_frame_len`]). Bytes of an
/// over-long frame are discarded up to the next delimiter. Every outcome is counted in
/// [`FrameDecoder::stats`].
pub struct FrameDecoder<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflowed: bool,
    stats: LinkStats,
}

impl<const N: usize> Default for FrameDecoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameDecoder<N> {
    /// An empty receiver.
    pub const fn new() -> Self {
        FrameDecoder {
            buf: [0; N],
            len: 0,
            overflowed: false,
            stats: LinkStats {
                frames_ok: 0,
                crc_errors: 0,
                framing_errors: 0,
                overflows: 0,
                bad_packets: 0,
            },
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Feeds one byte. Returns `Some` when it closes a frame: the message, or why the
    /// frame was dropped. Empty frames (two delimiters in a row) are ignored.
    pub fn push(&mut self, byte: u8) -> Option<Result<Message<'_>, FrameError>> {
        if byte != 0 {
            if self.len < N {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.overflowed, false) {
            self.stats.overflows = self.stats.overflows.saturating_add(1);
            return Some(Err(FrameError::Overflow));
        }
        if len == 0 {
            return None;
        }
        let result = match cobs::decode_in_place(&mut self.buf[..len]) {
            Ok(n) => parse_packet(&self.buf[..n]),
            Err(_) => Err(FrameError::Framing),
        };
        let counter = match &result {
            Ok(_) => &mut self.stats.frames_ok,
            Err(FrameError::Crc) => &mut self.stats.crc_errors,
            Err(FrameError::Framing) => &mut self.stats.framing_errors,
            Err(_) => &mut self.stats.bad_packets,
        };
        *counter = counter.saturating_add(1);
        Some(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descriptor::QueryCode;

    fn feed<const N: usize>(
        d: &mut FrameDecoder<N>,
        bytes: &[u8],
    ) -> Option<Result<(), FrameError>> {
        let mut last = None;
        for &b in bytes {
            if let Some(r) = d.push(b) {
                last = Some(r.map(|_| ()));
            }
        }
        last
    }

    #[test]
    fn query_round_trip_with_window() {
        let q = QueryCode::<300>::quantize(&[0.5f32; 300]).unwrap();
        let w = GeoWindow {
            centre: GeoPoint::from_degrees(30.3, 120.3).unwrap(),
            radius_m: 250.0,
        };
        let mut scratch = [0u8; max_query_packet_len(300)];
        let mut out = [0u8; max_frame_len(max_query_packet_len(300))];
        let n = encode_query(7, &q.as_query(), Some(&w), &mut scratch, &mut out).unwrap();
        assert_eq!(out[n - 1], 0);
        assert!(!out[..n - 1].contains(&0));
        let mut d = FrameDecoder::<400>::new();
        let mut got = None;
        for &b in &out[..n] {
            if let Some(r) = d.push(b) {
                match r.unwrap() {
                    Message::Query { seq, query, window } => {
                        assert_eq!(query, q.as_query());
                        got = Some((seq, window));
                    }
                    m => panic!("{m:?}"),
                }
            }
        }
        assert_eq!(got, Some((7, Some(w))));
        assert_eq!(d.stats().frames_ok, 1);
    }

    #[test]
    fn fix_and_stats_round_trip() {
        let report = FixReport {
            status: FixStatus::Ok,
            fix: Some(WireFix {
                position: GeoPoint::from_degrees(-33.9, 151.2).unwrap(),
                best_tile: 42,
                score: 0.731,
                confidence: 0.05,
                support: 3,
            }),
        };
        let mut out = [0u8; 64];
        let n = encode_fix(9, &report, &mut out).unwrap();
        let mut d = FrameDecoder::<64>::new();
        let msg = out[..n]
            .iter()
            .find_map(|&b| d.push(b).map(|r| r.map(|m| format_msg(&m))))
            .unwrap()
            .unwrap();
        assert_eq!(msg, Some((9, report)));
        let none = FixReport {
            status: FixStatus::NoTable,
            fix: None,
        };
        let n = encode_fix(10, &none, &mut out).unwrap();
        let msg = out[..n]
            .iter()
            .find_map(|&b| d.push(b).map(|r| r.map(|m| format_msg(&m))))
            .unwrap()
            .unwrap();
        assert_eq!(msg, Some((10, none)));
        let s = LinkStats {
            frames_ok: 1,
            crc_errors: 2,
            framing_errors: 3,
            overflows: 4,
            bad_packets: 5,
        };
        let n = encode_stats(11, &s, &mut out).unwrap();
        let mut got = None;
        for &b in &out[..n] {
            if let Some(Ok(Message::Stats { seq, stats })) = d.push(b) {
                got = Some((seq, stats));
            }
        }
        assert_eq!(got, Some((11, s)));
        assert_eq!(s.dropped(), 14);
    }

    fn format_msg(m: &Message<'_>) -> Option<(u16, FixReport)> {
        match m {
            Message::Fix { seq, report } => Some((*seq, *report)),
            _ => None,
        }
    }

    #[test]
    fn malformed_frames_are_counted_and_dropped() {
        let mut d = FrameDecoder::<64>::new();
        let mut good = [0u8; 16];
        let n = encode_stats_request(1, &mut good).unwrap();
        // Bit flip → CRC error.
        let mut bad = good;
        bad[2] ^= 0x10;
        assert_eq!(feed(&mut d, &bad[..n]), Some(Err(FrameError::Crc)));
        // Garbage that is not COBS / too short.
        assert_eq!(feed(&mut d, &[5, 1, 0]), Some(Err(FrameError::Framing)));
        // Over-long frame, then a good one: the decoder resyncs.
        assert_eq!(feed(&mut d, &[0x55; 100]), None);
        assert_eq!(feed(&mut d, &[0]), Some(Err(FrameError::Overflow)));
        assert_eq!(feed(&mut d, &good[..n]), Some(Ok(())));
        // Good CRC, unknown kind.
        let mut scratch = [0u8; 16];
        let mut out = [0u8; 16];
        let m = PacketWriter::new(&mut scratch, 0x33, 5)
            .unwrap()
            .finish(&mut out)
            .unwrap();
        assert_eq!(
            feed(&mut d, &out[..m]),
            Some(Err(FrameError::UnknownKind(0x33)))
        );
        // Empty frames are ignored.
        assert_eq!(feed(&mut d, &[0, 0, 0]), None);
        let s = d.stats();
        assert_eq!(
            (
                s.frames_ok,
                s.crc_errors,
                s.framing_errors,
                s.overflows,
                s.bad_packets
            ),
            (1, 1, 1, 1, 1)
        );
    }

    #[test]
    fn query_payload_checks() {
        let q = QueryCode::<4>::quantize(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        let mut scratch = [0u8; 64];
        let mut out = [0u8; 64];
        encode_query(1, &q.as_query(), None, &mut scratch, &mut out).unwrap();
        // Declared code length disagrees with the payload.
        let mut p = [0u8; 64];
        let plen = HEAD + QUERY_FIXED + 4;
        p[..plen].copy_from_slice(&scratch[..plen]);
        p[3] = 5;
        let crc = crate::table::format::CRC.checksum(&p[..plen]);
        p[plen..plen + 4].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(parse_packet(&p[..plen + 4]), Err(FrameError::BadPayload));
        // Output buffer too small.
        assert_eq!(
            encode_query(1, &q.as_query(), None, &mut scratch, &mut out[..8]),
            Err(FrameError::BufferTooSmall)
        );
        assert_eq!(
            encode_query(1, &q.as_query(), None, &mut scratch[..5], &mut out),
            Err(FrameError::BufferTooSmall)
        );
    }
}
