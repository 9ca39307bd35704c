//! MAVLink `GPS_INPUT` (message 232, common dialect) from the tracker's output: the message
//! through which PX4 and ArduPilot take a companion computer's position as if it came from a
//! GPS receiver (ArduPilot: `GPS1_TYPE = 14`, the `AP_GPS_MAV` driver).
//!
//! One frame per tracker update, MAVLink 2, encoded by the `mavlink` crate:
//! - **tracking:** fix type 3 (3-D: both autopilots' EKFs refuse to fuse less), latitude and
//!   longitude (the tracker's, already in 1e-7 degrees), the velocity north/east, and the
//!   horizontal accuracy from the tracker's covariance; altitude, vertical velocity and
//!   accuracies we do not estimate are flagged as not provided;
//! - **abstaining** (initialising or lost): fix type 0 and no position, so the autopilot
//!   sees the source drop out instead of fusing a guess.
//!
//! Sequence numbers count frames (wrapping at 256); GPS week time is not known and sent as 0.

use ::mavlink::dialects::common::{GpsFixType, GpsInputIgnoreFlags, MavMessage, GPS_INPUT_DATA};
use ::mavlink::{MAVLinkV2MessageRaw, MavHeader};

use crate::track::Estimate;
use crate::{Error, ErrorKind};

/// The longest MAVLink 2 frame (header 10, payload 255, CRC 2, signature 13).
pub const MAX_FRAME_LEN: usize = 280;
/// MAVLink's "number of satellites unknown".
pub const SATELLITES_UNKNOWN: u8 = 255;

/// Who sends, and the fields an autopilot checks that no camera measures.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GpsInputConfig {
    /// Sender system id (the vehicle's, usually 1).
    pub system_id: u8,
    /// Sender component id (default 220, `MAV_COMP_ID_GPS`).
    pub component_id: u8,
    /// Which GPS input this is, for autopilots with several (`GPS_INPUT.gps_id`).
    pub gps_id: u8,
    /// `satellites_visible`; default [`SATELLITES_UNKNOWN`]. Autopilots compare it with a
    /// minimum (PX4 `EKF2_REQ_NSATS`, 6 by default).
    pub satellites_visible: u8,
    /// HDOP sent as `horizontal accuracy / this` (a user-equivalent range error, metres);
    /// `None` (default) flags HDOP as not provided. ArduPilot's arming check compares HDOP
    /// with `GPS_HDOP_GOOD`, so it may need a value.
    pub hdop_uere_m: Option<f32>,
}

impl Default for GpsInputConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 220,
            gps_id: 0,
            satellites_visible: SATELLITES_UNKNOWN,
            hdop_uere_m: None,
        }
    }
}

/// Why a frame was not written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum MavlinkError {
    /// The output buffer is shorter than the frame.
    BufferTooSmall {
        /// Bytes the frame needs.
        needed: usize,
        /// Bytes the buffer has.
        available: usize,
    },
    /// The estimate holds a non-finite velocity or accuracy.
    NotFinite,
}

impl core::fmt::Display for MavlinkError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MavlinkError::BufferTooSmall { needed, available } => {
                write!(
                    f,
                    "MAVLink frame of {needed} bytes does not fit in {available}"
                )
            }
            MavlinkError::NotFinite => {
                f.write_str("the estimate's velocity or accuracy is not finite")
            }
        }
    }
}

impl Error for MavlinkError {
    fn kind(&self) -> ErrorKind {
        match self {
            MavlinkError::BufferTooSmall { .. } => ErrorKind::Capacity,
            MavlinkError::NotFinite => ErrorKind::InvalidInput,
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for MavlinkError {}

/// The `GPS_INPUT` fields for one tracker output at `time_usec` (microseconds since boot,
/// or since the epoch: the message lets the receiver tell them apart by magnitude).
pub fn gps_input(
    time_usec: u64,
    estimate: Option<&Estimate>,
    config: &GpsInputConfig,
) -> Result<GPS_INPUT_DATA, MavlinkError> {
    let mut data = GPS_INPUT_DATA {
        time_usec,
        gps_id: config.gps_id,
        satellites_visible: config.satellites_visible,
        ..GPS_INPUT_DATA::DEFAULT
    };
    let not_ours = GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_ALT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VDOP
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_VERT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY;
    let Some(e) = estimate else {
        data.fix_type = GpsFixType::GPS_FIX_TYPE_NO_GPS;
        data.ignore_flags = GpsInputIgnoreFlags::all();
        return Ok(data);
    };
    let [ve, vn] = e.velocity_e_n_mps;
    if !(ve.is_finite() && vn.is_finite() && e.sigma_m.is_finite()) {
        return Err(MavlinkError::NotFinite);
    }
    data.fix_type = GpsFixType::GPS_FIX_TYPE_3D_FIX;
    data.lat = e.position.lat_e7();
    data.lon = e.position.lon_e7();
    data.vn = vn as f32;
    data.ve = ve as f32;
    data.horiz_accuracy = e.sigma_m as f32;
    data.ignore_flags = not_ours;
    match config.hdop_uere_m {
        Some(uere) if uere > 0.0 && uere.is_finite() => data.hdop = data.horiz_accuracy / uere,
        _ => data.ignore_flags |= GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_HDOP,
    }
    Ok(data)
}

/// Writes `GPS_INPUT` frames with consecutive sequence numbers.
#[derive(Clone, Debug)]
pub struct GpsInputWriter {
    config: GpsInputConfig,
    sequence: u8,
}

impl GpsInputWriter {
    /// A writer whose first frame has sequence number 0.
    pub fn new(config: GpsInputConfig) -> Self {
        Self {
            config,
            sequence: 0,
        }
    }

    /// Encode the frame for one tracker output into `out`; returns its length. A failed
    /// write leaves `out` and the sequence number as they were.
    pub fn write(
        &mut self,
        time_usec: u64,
        estimate: Option<&Estimate>,
        out: &mut [u8],
    ) -> Result<usize, MavlinkError> {
        let data = gps_input(time_usec, estimate, &self.config)?;
        let header = MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, &MavMessage::GPS_INPUT(data));
        let bytes = raw.raw_bytes();
        let Some(dst) = out.get_mut(..bytes.len()) else {
            return Err(MavlinkError::BufferTooSmall {
                needed: bytes.len(),
                available: out.len(),
            });
        };
        dst.copy_from_slice(bytes);
        self.sequence = self.sequence.wrapping_add(1);
        Ok(bytes.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoPoint;

    fn estimate() -> Estimate {
        Estimate {
            position: GeoPoint::from_degrees(30.3212345, 120.3554321).unwrap(),
            velocity_e_n_mps: [3.5, -1.25],
            sigma_m: 12.5,
        }
    }

    #[test]
    fn tracking_sends_a_3d_fix_with_the_trackers_position_velocity_and_accuracy() {
        let d = gps_input(1_500_000, Some(&estimate()), &GpsInputConfig::default()).unwrap();
        assert_eq!((d.lat, d.lon), (303_212_345, 1_203_554_321));
        assert_eq!((d.vn, d.ve, d.horiz_accuracy), (-1.25, 3.5, 12.5));
        assert_eq!(d.fix_type, GpsFixType::GPS_FIX_TYPE_3D_FIX);
        assert_eq!(d.ignore_flags.bits(), 1 | 2 | 4 | 16 | 32 | 128);
        assert_eq!(d.satellites_visible, 255);
        let with_hdop = GpsInputConfig {
            hdop_uere_m: Some(5.0),
            ..Default::default()
        };
        let d = gps_input(0, Some(&estimate()), &with_hdop).unwrap();
        assert_eq!((d.hdop, d.ignore_flags.bits() & 2), (2.5, 0));
    }

    #[test]
    fn abstaining_sends_no_fix_and_no_position() {
        let d = gps_input(7, None, &GpsInputConfig::default()).unwrap();
        assert_eq!(d.fix_type, GpsFixType::GPS_FIX_TYPE_NO_GPS);
        assert_eq!((d.lat, d.lon, d.time_usec), (0, 0, 7));
        assert_eq!(d.ignore_flags.bits(), 0xff);
    }

    #[test]
    fn frames_count_their_sequence_and_a_short_buffer_changes_nothing() {
        let mut w = GpsInputWriter::new(GpsInputConfig::default());
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = w.write(1, Some(&estimate()), &mut buf).unwrap();
        // MAVLink 2: STX 0xFD, payload length, flags, seq, sys, comp, 24-bit id, payload, CRC.
        assert_eq!(buf[0], 0xfd);
        assert_eq!(n, 10 + buf[1] as usize + 2);
        assert_eq!((buf[4], buf[5], buf[6]), (0, 1, 220));
        assert_eq!(u32::from_le_bytes([buf[7], buf[8], buf[9], 0]), 232);
        let mut short = [0xaau8; 20];
        let err = w.write(2, Some(&estimate()), &mut short).unwrap_err();
        assert_eq!(
            err,
            MavlinkError::BufferTooSmall {
                needed: n,
                available: 20
            }
        );
        assert_eq!(err.kind(), ErrorKind::Capacity);
        assert!(short.iter().all(|&b| b == 0xaa));
        w.write(3, None, &mut buf).unwrap();
        assert_eq!(buf[4], 1, "the failed write did not take a sequence number");
        let bad = Estimate {
            sigma_m: f64::NAN,
            ..estimate()
        };
        assert_eq!(
            w.write(4, Some(&bad), &mut buf),
            Err(MavlinkError::NotFinite)
        );
    }
}
