//! The ground grid: crop centres every `spacing_m` over an area, in a local metric frame,
//! kept where the whole crop lies inside the imagery.

use std::path::Path;

use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};

use super::source::Georef;
use super::ImageryError;

/// The part of the imagery to tile: polygons in WGS-84 (each a list of rings; a point is
/// inside a polygon by the even-odd rule, so inner rings are holes).
#[derive(Clone, Debug, PartialEq)]
pub struct Area {
    /// Polygons, rings of `(lat, lon)` degrees.
    pub polygons: Vec<Vec<Vec<(f64, f64)>>>,
}

impl Area {
    /// `lon_min,lat_min,lon_max,lat_max` (GeoJSON's bbox order), or a GeoJSON file holding
    /// Polygons or MultiPolygons (a Geometry, Feature or FeatureCollection).
    pub fn parse(arg: &str) -> Result<Area, ImageryError> {
        let nums: Vec<&str> = arg.split(',').map(str::trim).collect();
        if nums.len() == 4 && nums.iter().all(|n| n.parse::<f64>().is_ok()) {
            let v: Vec<f64> = nums.iter().map(|n| n.parse().unwrap_or(f64::NAN)).collect();
            return Area::bbox(v[1], v[0], v[3], v[2]);
        }
        Area::from_geojson_file(Path::new(arg))
    }

    /// A latitude/longitude box.
    pub fn bbox(
        lat_min: f64,
        lon_min: f64,
        lat_max: f64,
        lon_max: f64,
    ) -> Result<Area, ImageryError> {
        let ok = [lat_min, lon_min, lat_max, lon_max]
            .iter()
            .all(|v| v.is_finite())
            && (-90.0..=90.0).contains(&lat_min)
            && (-90.0..=90.0).contains(&lat_max)
            && (-180.0..=180.0).contains(&lon_min)
            && (-180.0..=180.0).contains(&lon_max)
            && lat_min < lat_max
            && lon_min < lon_max;
        if !ok {
            return Err(ImageryError::BadArea(format!(
                "bbox lon {lon_min}..{lon_max}, lat {lat_min}..{lat_max} is empty or out of range"
            )));
        }
        let ring = vec![
            (lat_min, lon_min),
            (lat_min, lon_max),
            (lat_max, lon_max),
            (lat_max, lon_min),
        ];
        Ok(Area {
            polygons: vec![vec![ring]],
        })
    }

    fn from_geojson_file(path: &Path) -> Result<Area, ImageryError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ImageryError::BadArea(format!(
                "{}: neither lon_min,lat_min,lon_max,lat_max nor a readable GeoJSON file ({e})",
                path.display()
            ))
        })?;
        let gj: geojson::GeoJson = text
            .parse()
            .map_err(|e| ImageryError::BadArea(format!("{}: {e}", path.display())))?;
        let mut geoms = Vec::new();
        match gj {
            geojson::GeoJson::Geometry(g) => geoms.push(g),
            geojson::GeoJson::Feature(f) => geoms.extend(f.geometry),
            geojson::GeoJson::FeatureCollection(c) => {
                geoms.extend(c.features.into_iter().filter_map(|f| f.geometry))
            }
        }
        let mut polygons = Vec::new();
        let mut stack = geoms;
        while let Some(g) = stack.pop() {
            match g.value {
                geojson::GeometryValue::Polygon { coordinates } => polygons.push(coordinates),
                geojson::GeometryValue::MultiPolygon { coordinates } => {
                    polygons.extend(coordinates)
                }
                geojson::GeometryValue::GeometryCollection { geometries } => {
                    stack.extend(geometries)
                }
                other => {
                    return Err(ImageryError::BadArea(format!(
                        "{}: a {} has no area (Polygon or MultiPolygon only)",
                        path.display(),
                        other.type_name()
                    )))
                }
            }
        }
        let mut out = Vec::new();
        for poly in polygons {
            let mut rings = Vec::new();
            for ring in poly {
                let mut r = Vec::new();
                for p in ring {
                    let s = p.as_slice();
                    let (lon, lat) = (
                        s.first().copied().unwrap_or(f64::NAN),
                        s.get(1).copied().unwrap_or(f64::NAN),
                    );
                    if !(lon.is_finite()
                        && lat.is_finite()
                        && lat.abs() <= 90.0
                        && lon.abs() <= 180.0)
                    {
                        return Err(ImageryError::BadArea(format!(
                            "{}: position {s:?} is not a longitude, latitude",
                            path.display()
                        )));
                    }
                    r.push((lat, lon));
                }
                if r.len() >= 3 {
                    rings.push(r);
                }
            }
            if !rings.is_empty() {
                out.push(rings);
            }
        }
        if out.is_empty() {
            return Err(ImageryError::BadArea(format!(
                "{}: no polygon",
                path.display()
            )));
        }
        Ok(Area { polygons: out })
    }

    /// The imagery's own outline.
    pub fn of_imagery(georef: &Georef) -> Result<Area, ImageryError> {
        let ring: Vec<(f64, f64)> = georef
            .outline()
            .iter()
            .map(|g| (g.lat_deg(), g.lon_deg()))
            .collect();
        if ring.len() < 3 {
            return Err(ImageryError::BadArea(
                "the imagery's outline cannot be mapped to latitude/longitude".into(),
            ));
        }
        Ok(Area {
            polygons: vec![vec![ring]],
        })
    }

    /// Latitude/longitude bounds `(lat_min, lon_min, lat_max, lon_max)`.
    fn bounds(&self) -> (f64, f64, f64, f64) {
        self.polygons.iter().flatten().flatten().fold(
            (
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), &(lat, lon)| (a.min(lat), b.min(lon), c.max(lat), d.max(lon)),
        )
    }
}

/// Even-odd point-in-polygon over all rings of one polygon, in local metres.
fn inside(rings: &[Vec<LocalPoint>], p: LocalPoint) -> bool {
    let mut odd = false;
    for ring in rings {
        let n = ring.len();
        for i in 0..n {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            if (a.north_m > p.north_m) != (b.north_m > p.north_m) {
                let t = (p.north_m - a.north_m) / (b.north_m - a.north_m);
                if p.east_m < a.east_m + t * (b.east_m - a.east_m) {
                    odd = !odd;
                }
            }
        }
    }
    odd
}

/// One crop of the plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlannedTile {
    /// The table's tile id: the point's index among the area's grid points (north to
    /// south, west to east), so it does not depend on the imagery's extent.
    pub tile_id: u32,
    /// The crop's centre.
    pub centre: GeoPoint,
    /// Its grid indices `(east, north)`: the centre is `spacing_m` times them from the
    /// area's centre.
    pub grid: (i64, i64),
}

/// The crops to cut.
#[derive(Clone, Debug, PartialEq)]
pub struct GridPlan {
    /// Crops whose whole footprint lies inside the imagery, in tile-id order.
    pub tiles: Vec<PlannedTile>,
    /// Grid points in the area (some may fall off the imagery).
    pub in_area: usize,
    /// Grid step, metres.
    pub spacing_m: f64,
    /// Ground side of each crop, metres.
    pub tile_m: f64,
    /// Grid indices of the area's north-west corner point `(west-most east index,
    /// north-most north index)`: where region cells are counted from.
    pub north_west: (i64, i64),
}

/// Most grid points a plan may hold (a 100 km² area at 10 m spacing).
pub const MAX_GRID_POINTS: usize = 1_000_000;

/// Plans the grid: points every `spacing_m` in a local frame about the area's centre, in
/// the area, whose `tile_m` square crop lies inside the imagery.
pub fn plan_grid(
    georef: &Georef,
    area: &Area,
    spacing_m: f64,
    tile_m: f64,
) -> Result<GridPlan, ImageryError> {
    if !(spacing_m.is_finite() && spacing_m >= 1.0) {
        return Err(ImageryError::BadParameter(format!(
            "--spacing-m must be >= 1 m, got {spacing_m}"
        )));
    }
    if !(tile_m.is_finite() && (4.0..=5000.0).contains(&tile_m)) {
        return Err(ImageryError::BadParameter(format!(
            "--tile-m must be within 4..5000 m, got {tile_m}"
        )));
    }
    let (la0, lo0, la1, lo1) = area.bounds();
    let centre = GeoPoint::from_degrees((la0 + la1) / 2.0, (lo0 + lo1) / 2.0)
        .map_err(|e| ImageryError::BadArea(e.to_string()))?;
    let frame = LocalFrame::new(centre);
    let local = |lat: f64, lon: f64| {
        GeoPoint::from_degrees(lat, lon)
            .map(|g| frame.to_local(g))
            .map_err(|e| ImageryError::BadArea(e.to_string()))
    };
    let mut polys = Vec::new();
    let (mut e0, mut n0, mut e1, mut n1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for poly in &area.polygons {
        let mut rings = Vec::new();
        for ring in poly {
            let r = ring
                .iter()
                .map(|&(lat, lon)| local(lat, lon))
                .collect::<Result<Vec<_>, _>>()?;
            for p in &r {
                (e0, n0, e1, n1) = (
                    e0.min(p.east_m),
                    n0.min(p.north_m),
                    e1.max(p.east_m),
                    n1.max(p.north_m),
                );
            }
            rings.push(r);
        }
        polys.push(rings);
    }
    let (i0, i1) = (
        (e0 / spacing_m).ceil() as i64,
        (e1 / spacing_m).floor() as i64,
    );
    let (j0, j1) = (
        (n0 / spacing_m).ceil() as i64,
        (n1 / spacing_m).floor() as i64,
    );
    let cells = (i1 - i0 + 1).max(0) as u128 * (j1 - j0 + 1).max(0) as u128;
    if cells > 4 * MAX_GRID_POINTS as u128 {
        return Err(ImageryError::BadParameter(format!(
            "the area holds about {cells} grid points at {spacing_m} m (at most {MAX_GRID_POINTS}): \
             split it (`--area`) or widen --spacing-m"
        )));
    }
    let mut tiles = Vec::new();
    let mut in_area = 0usize;
    for j in (j0..=j1).rev() {
        for i in i0..=i1 {
            let p = LocalPoint {
                east_m: i as f64 * spacing_m,
                north_m: j as f64 * spacing_m,
            };
            if !polys.iter().any(|rings| inside(rings, p)) {
                continue;
            }
            let id = in_area;
            in_area += 1;
            if in_area > MAX_GRID_POINTS {
                return Err(ImageryError::BadParameter(format!(
                    "more than {MAX_GRID_POINTS} grid points in the area: split it or widen --spacing-m"
                )));
            }
            let centre = frame.to_geo(p);
            let fits = crop_outline(centre, tile_m).iter().all(|&g| {
                georef
                    .to_pixel(g.lat_deg(), g.lon_deg())
                    .is_some_and(|(x, y)| georef.inside(x, y, 1.0))
            });
            if fits {
                tiles.push(PlannedTile {
                    tile_id: id as u32,
                    centre,
                    grid: (i, j),
                });
            }
        }
    }
    if tiles.is_empty() {
        return Err(ImageryError::AreaOutsideImagery { planned: in_area });
    }
    Ok(GridPlan {
        tiles,
        in_area,
        spacing_m,
        tile_m,
        north_west: (i0, j1),
    })
}

/// The corners and edge midpoints of a north-up `tile_m` square about `centre`.
fn crop_outline(centre: GeoPoint, tile_m: f64) -> Vec<GeoPoint> {
    let f = LocalFrame::new(centre);
    let h = tile_m / 2.0;
    [
        (-h, -h),
        (0.0, -h),
        (h, -h),
        (h, 0.0),
        (h, h),
        (0.0, h),
        (-h, h),
        (-h, 0.0),
    ]
    .iter()
    .map(|&(e, n)| {
        f.to_geo(LocalPoint {
            east_m: e,
            north_m: n,
        })
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imagery::{Affine, Crs};

    /// A 4326 raster of 0.01° × 0.01° at 1e-5° a pixel (≈ 1.1 m), south-west at (47, 8).
    fn raster() -> Georef {
        Georef {
            affine: Affine {
                x0: 8.0,
                y0: 47.01,
                sx: 1e-5,
                sy: -1e-5,
            },
            crs: Crs::from_epsg(4326).unwrap(),
            extent: crate::imagery::PixelRect {
                x0: 0,
                y0: 0,
                x1: 1000,
                y1: 1000,
            },
        }
    }

    #[test]
    fn grid_points_are_spaced_in_metres_and_crops_stay_inside() {
        let g = raster();
        let plan = plan_grid(&g, &Area::of_imagery(&g).unwrap(), 50.0, 100.0).unwrap();
        // ≈ 760 m × 1112 m: 16 × 23 points in the area, minus the ones whose crop sticks out.
        assert!(plan.in_area > plan.tiles.len() && !plan.tiles.is_empty());
        let a = plan.tiles[0].centre;
        let b = plan.tiles[1].centre;
        let d = ceusp_edge::geo::haversine_m(a, b);
        assert!((d - 50.0).abs() < 0.05, "{d}");
        assert!(a.lat_deg() >= b.lat_deg() && a.lon_deg() < b.lon_deg());
        for t in &plan.tiles {
            let (x, y) = g.to_pixel(t.centre.lat_deg(), t.centre.lon_deg()).unwrap();
            assert!(
                x >= 45.0 && y >= 45.0 && x <= 955.0 && y <= 955.0,
                "{x} {y}"
            );
        }
        let ids: Vec<u32> = plan.tiles.iter().map(|t| t.tile_id).collect();
        assert!(ids.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn areas_are_parsed_and_checked() {
        let g = raster();
        let a = Area::parse("8.002,47.002,8.004,47.004").unwrap();
        let plan = plan_grid(&g, &a, 25.0, 40.0).unwrap();
        assert!(plan.tiles.len() >= 6 && plan.tiles.len() == plan.in_area);
        // Outside the imagery: a typed error, not an empty table.
        let far = Area::parse("9.0,47.0,9.01,47.01").unwrap();
        assert!(matches!(
            plan_grid(&g, &far, 25.0, 40.0),
            Err(ImageryError::AreaOutsideImagery { .. })
        ));
        for bad in [
            "8.004,47.002,8.002,47.004",
            "8,47,8,nan",
            "no-such-file.geojson",
        ] {
            assert!(
                matches!(Area::parse(bad), Err(ImageryError::BadArea(_))),
                "{bad}"
            );
        }
        assert!(matches!(
            plan_grid(&g, &a, 0.5, 40.0),
            Err(ImageryError::BadParameter(_))
        ));
        assert!(matches!(
            plan_grid(&g, &a, 25.0, f64::NAN),
            Err(ImageryError::BadParameter(_))
        ));
    }

    #[test]
    fn geojson_polygons_with_holes() {
        let dir = std::env::temp_dir().join(format!("ceusp-area-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("area.geojson");
        // A square with a square hole, inside a Feature.
        std::fs::write(
            &path,
            r#"{"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[
              [[8.001,47.001],[8.009,47.001],[8.009,47.009],[8.001,47.009],[8.001,47.001]],
              [[8.004,47.004],[8.006,47.004],[8.006,47.006],[8.004,47.006],[8.004,47.004]]]}}"#,
        )
        .unwrap();
        let area = Area::parse(path.to_str().unwrap()).unwrap();
        let plan = plan_grid(&raster(), &area, 20.0, 20.0).unwrap();
        let hole = plan.tiles.iter().any(|t| {
            (47.0042..47.0058).contains(&t.centre.lat_deg())
                && (8.0042..8.0058).contains(&t.centre.lon_deg())
        });
        assert!(!hole && plan.tiles.len() > 100);
        std::fs::write(&path, r#"{"type":"Point","coordinates":[8.0,47.0]}"#).unwrap();
        assert!(matches!(
            Area::parse(path.to_str().unwrap()),
            Err(ImageryError::BadArea(_))
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
