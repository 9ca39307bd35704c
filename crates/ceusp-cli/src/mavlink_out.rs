//! A flight's tracker output as MAVLink `GPS_INPUT` frames, to an autopilot link.
//!
//! The frames come from the core (`ceusp_edge::mavlink`), one per flight frame, with the
//! flight's time as `time_usec`. The link is a UDP peer (a PX4 / ArduPilot SITL or a
//! MAVLink router), a serial device (its baud rate set beforehand, e.g. `stty`), or a file
//! (a recording, what the tests decode).

use std::io::Write;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use ceusp_edge::mavlink::{GpsInputConfig, GpsInputWriter, MavlinkError, MAX_FRAME_LEN};

use crate::eval::flight::FrameResult;

/// Where the frames go: `udp:HOST:PORT`, `serial:DEVICE` or `file:PATH`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Endpoint {
    /// Datagrams to this address, one frame each.
    Udp(String),
    /// A serial device, written as a byte stream.
    Serial(PathBuf),
    /// A file of concatenated frames (replaced).
    File(PathBuf),
}

impl std::str::FromStr for Endpoint {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("want udp:HOST:PORT, serial:DEVICE or file:PATH, got {s:?}");
        let (scheme, rest) = s.split_once(':').ok_or_else(bad)?;
        if rest.is_empty() {
            return Err(bad());
        }
        match scheme {
            "udp" => {
                let port = rest.rsplit_once(':').map(|(_, p)| p).ok_or_else(bad)?;
                port.parse::<u16>()
                    .map_err(|_| format!("{s:?}: {port:?} is not a UDP port"))?;
                Ok(Endpoint::Udp(rest.to_string()))
            }
            "serial" => Ok(Endpoint::Serial(PathBuf::from(rest))),
            "file" => Ok(Endpoint::File(PathBuf::from(rest))),
            _ => Err(bad()),
        }
    }
}

/// The `GPS_INPUT` frames of a flight, in order: what the tracker said after each frame.
pub fn gps_input_frames(
    run: &[FrameResult],
    config: GpsInputConfig,
) -> Result<Vec<Vec<u8>>, MavlinkError> {
    let mut writer = GpsInputWriter::new(config);
    let mut buf = [0u8; MAX_FRAME_LEN];
    run.iter()
        .map(|r| {
            let time_usec = (r.time_s.max(0.0) * 1e6).round() as u64;
            let n = writer.write(time_usec, r.tracked.as_ref(), &mut buf)?;
            Ok(buf[..n].to_vec())
        })
        .collect()
}

/// Send a flight's frames; with `pace`, each at its frame's time after the first (a replay
/// in real time, as an autopilot expects), otherwise back to back.
pub fn send(
    endpoint: &Endpoint,
    run: &[FrameResult],
    frames: &[Vec<u8>],
    pace: bool,
) -> std::io::Result<()> {
    // Each frame through `put`, at its flight time after the first when pacing.
    let paced = |put: &mut dyn FnMut(&[u8]) -> std::io::Result<()>| -> std::io::Result<()> {
        let start = Instant::now();
        let t0 = run.first().map_or(0.0, |r| r.time_s);
        for (r, f) in run.iter().zip(frames) {
            if pace {
                let due = Duration::from_secs_f64((r.time_s - t0).max(0.0));
                if let Some(d) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(d);
                }
            }
            put(f)?;
        }
        Ok(())
    };
    match endpoint {
        Endpoint::Udp(addr) => {
            let socket = UdpSocket::bind("0.0.0.0:0")?;
            socket.connect(addr)?;
            paced(&mut |f| socket.send(f).map(drop))?;
        }
        Endpoint::Serial(path) => {
            let mut dev = std::fs::OpenOptions::new().write(true).open(path)?;
            paced(&mut |f| dev.write_all(f))?;
            dev.flush()?;
        }
        Endpoint::File(path) => {
            // A recording is written whole, atomically: a failed run leaves the old one.
            let bytes: Vec<u8> = frames.concat();
            crate::fsio::write_atomic(path, &bytes).map_err(std::io::Error::other)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_bad_ones_say_what_is_wanted() {
        assert_eq!(
            "udp:127.0.0.1:14550".parse(),
            Ok(Endpoint::Udp("127.0.0.1:14550".into()))
        );
        assert_eq!(
            "serial:/dev/ttyUSB0".parse(),
            Ok(Endpoint::Serial("/dev/ttyUSB0".into()))
        );
        assert_eq!("file:gps.bin".parse(), Ok(Endpoint::File("gps.bin".into())));
        for bad in ["", "udp:", "udp:host", "tcp:h:1", "file:", "gps.bin"] {
            let e = bad.parse::<Endpoint>().unwrap_err();
            assert!(e.contains("want udp:HOST:PORT"), "{bad:?}: {e}");
        }
        assert!("udp:h:99999"
            .parse::<Endpoint>()
            .unwrap_err()
            .contains("not a UDP port"));
    }
}
