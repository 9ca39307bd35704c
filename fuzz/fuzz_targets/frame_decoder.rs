//! Byte streams → `FrameDecoder`: every frame is either a message or a counted error,
//! nothing panics, and the counters add up.
//!
//! Odd first byte: the rest is a raw byte stream (framing, COBS and CRC errors).
//! Even first byte: the rest is split into packets (each led by a length byte) that are
//! CRC-sealed and COBS-framed here, so the fuzzer reaches the packet parser itself.
#![no_main]

use ceusp_edge::protocol::FrameDecoder;
use ceusp_edge::table::format::CRC;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let stream = if mode & 1 == 1 { rest.to_vec() } else { seal_packets(rest) };
    let mut d = FrameDecoder::<3000>::new();
    let (mut ok, mut err) = (0u32, 0u32);
    for &b in &stream {
        match d.push(b) {
            Some(Ok(_)) => ok += 1,
            Some(Err(_)) => err += 1,
            None => {}
        }
    }
    let s = d.stats();
    assert_eq!(s.frames_ok, ok);
    assert_eq!(s.dropped(), err);
});

fn seal_packets(mut rest: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some((&len, tail)) = rest.split_first() {
        let n = (len as usize * 12).min(tail.len());
        let (packet, next) = tail.split_at(n);
        rest = next;
        let mut p = packet.to_vec();
        p.extend_from_slice(&CRC.checksum(packet).to_le_bytes());
        let mut enc = vec![0u8; p.len() + p.len() / 254 + 2];
        let m = cobs::encode(&p, &mut enc);
        out.extend_from_slice(&enc[..m]);
        out.push(0);
    }
    out
}
