//! The geographic restriction of a search, tested cheaply per entry.

use super::{GeoWindow, SearchError};
use crate::geo::{GeoPoint, LocalFrame};

/// A precomputed window test: an integer bounding box first, then the exact distance.
pub(super) struct WindowTest {
    frame: LocalFrame,
    radius2: f64,
    lat_lo: i64,
    lat_hi: i64,
    lon_e7_span: i64,
    lon_centre: i64,
}

impl WindowTest {
    pub(super) fn new(w: &GeoWindow) -> Result<Self, SearchError> {
        if w.radius_m.is_nan() || w.radius_m < 0.0 || w.radius_m.is_infinite() {
            return Err(SearchError::BadWindow);
        }
        let frame = LocalFrame::new(w.centre);
        let m_per_e7_lat =
            crate::geo::EARTH_RADIUS_M * core::f64::consts::PI / 180.0 / crate::geo::E7;
        let cos_lat = libm::cos(w.centre.lat_deg().to_radians()).max(1e-9);
        // +1 unit of slack so rounding never excludes a tile the exact test would keep.
        // Spans are capped at the whole globe, so a huge radius cannot overflow.
        const GLOBE_E7: i64 = 3_600_000_000;
        let dlat = ((w.radius_m / m_per_e7_lat) as i64)
            .saturating_add(1)
            .min(GLOBE_E7);
        let dlon = ((w.radius_m / (m_per_e7_lat * cos_lat)) as i64)
            .saturating_add(1)
            .min(GLOBE_E7);
        Ok(WindowTest {
            frame,
            radius2: w.radius_m * w.radius_m,
            lat_lo: w.centre.lat_e7() as i64 - dlat,
            lat_hi: w.centre.lat_e7() as i64 + dlat,
            lon_e7_span: dlon,
            lon_centre: w.centre.lon_e7() as i64,
        })
    }

    pub(super) fn contains(&self, p: GeoPoint) -> bool {
        self.contains_e7(p.lat_e7(), p.lon_e7())
    }

    /// [`WindowTest::contains`] on raw degrees × 10⁷ (a validated record's position).
    #[inline]
    pub(super) fn contains_e7(&self, lat_e7: i32, lon_e7: i32) -> bool {
        let lat = lat_e7 as i64;
        if lat < self.lat_lo || lat > self.lat_hi {
            return false;
        }
        let mut dlon = (lon_e7 as i64 - self.lon_centre).abs();
        if dlon > 1_800_000_000 {
            dlon = 3_600_000_000 - dlon;
        }
        if dlon > self.lon_e7_span {
            return false;
        }
        let Ok(p) = GeoPoint::from_e7(lat_e7, lon_e7) else {
            return false;
        };
        let l = self.frame.to_local(p);
        l.east_m * l.east_m + l.north_m * l.north_m <= self.radius2
    }
}
