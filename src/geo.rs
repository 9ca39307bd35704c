//! Geographic positions and the local metric frame.
//!
//! Positions are stored as integer degrees × 10⁷ (≈ 1.1 cm at the equator), the same
//! resolution the flash table uses, so a position survives a round trip through the
//! table bit for bit. Arithmetic is done in `f64` (software on a Cortex-M4F, but only
//! a handful of operations per fix).
//!
//! Two distance models:
//! - [`haversine_m`]: great-circle distance on a sphere of radius [`EARTH_RADIUS_M`],
//!   the reference for every "error in metres" this crate reports;
//! - [`LocalFrame`]: an equirectangular projection about a reference point, exact enough
//!   at table scale (a few km: < 0.1 % error within 10 km at mid latitudes) and cheap
//!   enough for the search window and the position estimator.

use core::fmt;

/// Mean Earth radius (IUGG), metres.
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Integer units per degree of the stored coordinates.
pub const E7: f64 = 1e7;

/// A WGS-84 latitude/longitude, stored at 1e-7° resolution.
///
/// Construct with [`GeoPoint::from_degrees`] (checked) or [`GeoPoint::from_e7`] (checked).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GeoPoint {
    lat_e7: i32,
    lon_e7: i32,
}

/// A coordinate outside the valid range (or not finite).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum GeoError {
    /// Latitude not in [-90°, 90°], or not finite.
    LatitudeOutOfRange,
    /// Longitude not in [-180°, 180°], or not finite.
    LongitudeOutOfRange,
}

impl fmt::Display for GeoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GeoError::LatitudeOutOfRange => f.write_str("latitude outside [-90, 90] degrees"),
            GeoError::LongitudeOutOfRange => f.write_str("longitude outside [-180, 180] degrees"),
        }
    }
}

impl core::error::Error for GeoError {}

impl crate::Error for GeoError {
    fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::InvalidInput
    }
}

const LAT_MAX_E7: i32 = 900_000_000;
const LON_MAX_E7: i32 = 1_800_000_000;

impl GeoPoint {
    /// From integer degrees × 10⁷, range-checked.
    pub const fn from_e7(lat_e7: i32, lon_e7: i32) -> Result<Self, GeoError> {
        if lat_e7 < -LAT_MAX_E7 || lat_e7 > LAT_MAX_E7 {
            return Err(GeoError::LatitudeOutOfRange);
        }
        if lon_e7 < -LON_MAX_E7 || lon_e7 > LON_MAX_E7 {
            return Err(GeoError::LongitudeOutOfRange);
        }
        Ok(GeoPoint { lat_e7, lon_e7 })
    }

    /// From degrees, rounded to the nearest 1e-7°, range-checked (NaN and ±∞ are rejected).
    pub fn from_degrees(lat_deg: f64, lon_deg: f64) -> Result<Self, GeoError> {
        if lat_deg.is_nan() || lat_deg.abs() > 90.0 {
            return Err(GeoError::LatitudeOutOfRange);
        }
        if lon_deg.is_nan() || lon_deg.abs() > 180.0 {
            return Err(GeoError::LongitudeOutOfRange);
        }
        Self::from_e7(
            libm::round(lat_deg * E7) as i32,
            libm::round(lon_deg * E7) as i32,
        )
    }

    /// Latitude in degrees × 10⁷.
    pub const fn lat_e7(&self) -> i32 {
        self.lat_e7
    }

    /// Longitude in degrees × 10⁷.
    pub const fn lon_e7(&self) -> i32 {
        self.lon_e7
    }

    /// Latitude in degrees.
    pub fn lat_deg(&self) -> f64 {
        self.lat_e7 as f64 / E7
    }

    /// Longitude in degrees.
    pub fn lon_deg(&self) -> f64 {
        self.lon_e7 as f64 / E7
    }
}

impl fmt::Display for GeoPoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.7}, {:.7}", self.lat_deg(), self.lon_deg())
    }
}

/// Great-circle distance in metres (haversine formula, spherical Earth).
pub fn haversine_m(a: GeoPoint, b: GeoPoint) -> f64 {
    let (la1, la2) = (a.lat_deg().to_radians(), b.lat_deg().to_radians());
    let dlat = la2 - la1;
    let dlon = (b.lon_deg() - a.lon_deg()).to_radians();
    let s1 = libm::sin(dlat / 2.0);
    let s2 = libm::sin(dlon / 2.0);
    let h = s1 * s1 + libm::cos(la1) * libm::cos(la2) * s2 * s2;
    2.0 * EARTH_RADIUS_M * libm::asin(libm::sqrt(h.clamp(0.0, 1.0)))
}

/// A point in a [`LocalFrame`]: metres east and north of the frame's origin.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LocalPoint {
    /// Metres east of the origin.
    pub east_m: f64,
    /// Metres north of the origin.
    pub north_m: f64,
}

impl LocalPoint {
    /// Euclidean distance to another local point, metres.
    pub fn distance_m(&self, other: &LocalPoint) -> f64 {
        let de = self.east_m - other.east_m;
        let dn = self.north_m - other.north_m;
        libm::sqrt(de * de + dn * dn)
    }
}

/// Equirectangular projection about an origin: flat metres for table-scale areas.
///
/// `east = R·cos(lat₀)·Δlon`, `north = R·Δlat` (radians). Longitude differences are
/// wrapped to (-180°, 180°] so a table that straddles the antimeridian still works.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LocalFrame {
    origin: GeoPoint,
    metres_per_deg_lat: f64,
    metres_per_deg_lon: f64,
}

impl LocalFrame {
    /// A frame centred on `origin`.
    pub fn new(origin: GeoPoint) -> Self {
        let m_per_deg = EARTH_RADIUS_M * core::f64::consts::PI / 180.0;
        LocalFrame {
            origin,
            metres_per_deg_lat: m_per_deg,
            metres_per_deg_lon: m_per_deg * libm::cos(origin.lat_deg().to_radians()),
        }
    }

    /// The frame's origin.
    pub fn origin(&self) -> GeoPoint {
        self.origin
    }

    /// Geographic → local metres.
    pub fn to_local(&self, p: GeoPoint) -> LocalPoint {
        let dlat = (p.lat_e7 as i64 - self.origin.lat_e7 as i64) as f64 / E7;
        let mut dlon_e7 = p.lon_e7 as i64 - self.origin.lon_e7 as i64;
        if dlon_e7 > LON_MAX_E7 as i64 {
            dlon_e7 -= 2 * LON_MAX_E7 as i64;
        } else if dlon_e7 <= -(LON_MAX_E7 as i64) {
            dlon_e7 += 2 * LON_MAX_E7 as i64;
        }
        LocalPoint {
            east_m: dlon_e7 as f64 / E7 * self.metres_per_deg_lon,
            north_m: dlat * self.metres_per_deg_lat,
        }
    }

    /// Local metres → geographic (latitude clamped to the poles, longitude wrapped).
    pub fn to_geo(&self, p: LocalPoint) -> GeoPoint {
        let lat = (self.origin.lat_deg() + p.north_m / self.metres_per_deg_lat).clamp(-90.0, 90.0);
        let dlon = if self.metres_per_deg_lon > 0.0 {
            p.east_m / self.metres_per_deg_lon
        } else {
            0.0
        };
        let mut lon = self.origin.lon_deg() + dlon;
        if !lon.is_finite() || !lat.is_finite() {
            return self.origin;
        }
        lon = libm::fmod(lon + 180.0, 360.0);
        if lon < 0.0 {
            lon += 360.0;
        }
        lon -= 180.0;
        // In range by construction; fall back to the origin rather than panic.
        GeoPoint::from_degrees(lat, lon).unwrap_or(self.origin)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(lat: f64, lon: f64) -> GeoPoint {
        GeoPoint::from_degrees(lat, lon).unwrap()
    }

    #[test]
    fn range_checks() {
        assert_eq!(
            GeoPoint::from_degrees(90.1, 0.0),
            Err(GeoError::LatitudeOutOfRange)
        );
        assert_eq!(
            GeoPoint::from_degrees(0.0, -180.5),
            Err(GeoError::LongitudeOutOfRange)
        );
        assert_eq!(
            GeoPoint::from_degrees(f64::NAN, 0.0),
            Err(GeoError::LatitudeOutOfRange)
        );
        assert_eq!(
            GeoPoint::from_degrees(0.0, f64::INFINITY),
            Err(GeoError::LongitudeOutOfRange)
        );
        assert!(GeoPoint::from_e7(i32::MAX, 0).is_err());
        assert!(GeoPoint::from_degrees(-90.0, 180.0).is_ok());
    }

    #[test]
    fn e7_resolution_round_trip() {
        let g = p(30.123_456_7, 120.765_432_1);
        assert_eq!(g.lat_e7(), 301_234_567);
        assert_eq!(g.lon_e7(), 1_207_654_321);
        assert_eq!(p(g.lat_deg(), g.lon_deg()), g);
    }

    #[test]
    fn haversine_known_distances() {
        // One degree of latitude on the mean sphere: R·π/180.
        let d = haversine_m(p(0.0, 0.0), p(1.0, 0.0));
        assert!((d - 111_195.08).abs() < 0.01, "{d}");
        // Paris–London, reference ≈ 343.5 km on the 6371 km sphere.
        let d = haversine_m(p(48.8566, 2.3522), p(51.5074, -0.1278));
        assert!((d - 343_556.0).abs() < 300.0, "{d}");
        assert_eq!(haversine_m(p(10.0, 10.0), p(10.0, 10.0)), 0.0);
    }

    #[test]
    fn local_frame_matches_haversine_at_table_scale() {
        let frame = LocalFrame::new(p(30.32, 120.36));
        for (dlat, dlon) in [(0.005, 0.0), (0.0, 0.01), (-0.01, 0.008), (0.02, -0.02)] {
            let q = p(30.32 + dlat, 120.36 + dlon);
            let l = frame.to_local(q);
            let flat = libm::sqrt(l.east_m * l.east_m + l.north_m * l.north_m);
            let true_d = haversine_m(frame.origin(), q);
            assert!((flat - true_d).abs() / true_d < 1e-3, "{flat} vs {true_d}");
            // Round trip to within the stored resolution.
            let back = frame.to_geo(l);
            assert!((back.lat_e7() - q.lat_e7()).abs() <= 1);
            assert!((back.lon_e7() - q.lon_e7()).abs() <= 1);
        }
    }

    #[test]
    fn antimeridian_wraps() {
        let frame = LocalFrame::new(p(0.0, 179.999));
        let l = frame.to_local(p(0.0, -179.999));
        assert!((l.east_m - 222.39).abs() < 0.1, "{}", l.east_m);
        let back = frame.to_geo(l);
        assert_eq!(back.lon_e7(), -1_799_990_000);
    }
}
