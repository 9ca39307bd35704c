//! What is evaluated: query images and gallery tiles with their true positions.

use std::path::{Path, PathBuf};

use super::EvalError;
use ceusp_edge::geo::GeoPoint;
use ceusp_sim::dataset::{DenseUav, DenseView, Location};

/// Satellite views of one DenseUAV location, in tile-id order (`tile_id = location × 8 + view`).
const SAT_VIEWS: usize = 6;

/// One image with its ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    /// The location (class) it shows: queries and gallery tiles of the same location match.
    pub location: String,
    /// The table's tile id for gallery tiles (DenseUAV: `location × 8 + view`, view 0–5 in
    /// `DenseView::satellites()` order); the image index for queries.
    pub tile_id: u32,
    /// True position (the location's GPS).
    pub position: GeoPoint,
    /// The image file.
    pub path: PathBuf,
    /// Flight height in metres for drone images and height-scaled satellite crops.
    pub height_m: Option<u32>,
}

/// Queries and gallery of one evaluation.
#[derive(Clone, Debug, Default)]
pub struct Split {
    /// Drone images.
    pub queries: Vec<Item>,
    /// Satellite tiles.
    pub gallery: Vec<Item>,
}

fn location_number(loc: &Location, fallback: usize) -> u32 {
    loc.id.parse::<u32>().unwrap_or(fallback as u32)
}

fn view_height(path: &Path) -> (Option<DenseView>, Option<u32>) {
    let view = path
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(DenseView::parse);
    let h = match view {
        Some(DenseView::Drone(h)) | Some(DenseView::Satellite(h, _)) => Some(h.metres() as u32),
        None => None,
    };
    (view, h)
}

impl Split {
    /// The DenseUAV test protocol: `test/query_drone` against `test/gallery_satellite`
    /// (which, as in DenseUAV, also holds the training area's tiles as distractors).
    pub fn denseuav(root: &Path) -> Result<Split, EvalError> {
        let ds = DenseUav::open(root)?;
        let pos = |loc: &Location| {
            ds.position(&loc.id)
                .ok_or_else(|| EvalError::MissingPosition(loc.id.clone()))
        };
        let mut split = Split::default();
        for loc in &ds.query_drone {
            let position = pos(loc)?;
            for p in &loc.images {
                let (_, height_m) = view_height(p);
                split.queries.push(Item {
                    location: loc.id.clone(),
                    tile_id: split.queries.len() as u32,
                    position,
                    path: p.clone(),
                    height_m,
                });
            }
        }
        for (li, loc) in ds.gallery_satellite.iter().enumerate() {
            let position = pos(loc)?;
            let base = location_number(loc, li)
                .checked_mul(8)
                .ok_or_else(|| EvalError::BadInput(format!("location id {} too large", loc.id)))?;
            for (k, p) in loc.images.iter().enumerate() {
                let (view, height_m) = view_height(p);
                let v = view
                    .and_then(|v| DenseView::satellites().iter().position(|s| *s == v))
                    .unwrap_or(SAT_VIEWS + k.min(1));
                split.gallery.push(Item {
                    location: loc.id.clone(),
                    tile_id: base + v as u32,
                    position,
                    path: p.clone(),
                    height_m,
                });
            }
        }
        if split.queries.is_empty() || split.gallery.is_empty() {
            return Err(EvalError::BadInput(format!(
                "{}: no query or no gallery images",
                root.display()
            )));
        }
        Ok(split)
    }

    /// A gallery from a folder of tiles and a CSV of `file,lat,lon[,tile_id]` rows
    /// (a first row naming the columns, e.g. `file,lat,lon`, is skipped; a UTF-8 BOM is
    /// ignored; `tile_id` on every row or on none; ids and files unique; file names are
    /// relative to `dir`).
    pub fn tiles(dir: &Path, csv: &Path) -> Result<Vec<Item>, EvalError> {
        let text = std::fs::read_to_string(csv).map_err(|source| EvalError::Io {
            path: csv.to_path_buf(),
            source,
        })?;
        // Spreadsheets write a UTF-8 byte-order mark; it is not part of the first field.
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        let mut out = Vec::new();
        // Whether rows carry a tile_id: set by the first data row, required of the rest.
        let mut explicit_ids: Option<(bool, usize)> = None;
        let mut ids = std::collections::HashMap::<u32, usize>::new();
        let mut files = std::collections::HashMap::<String, usize>::new();
        let mut first_row = true;
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let line_no = n + 1;
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            let bad = |why: String| EvalError::BadCsv {
                path: csv.to_path_buf(),
                line: line_no,
                reason: why,
            };
            let is_header = first_row && is_header_row(&cols);
            first_row = false;
            if is_header {
                continue;
            }
            if cols.len() < 3 {
                return Err(bad("expected file,lat,lon[,tile_id]".into()));
            }
            let (Ok(lat), Ok(lon)) = (cols[1].parse::<f64>(), cols[2].parse::<f64>()) else {
                return Err(bad(format!(
                    "latitude/longitude `{}`, `{}` are not numbers (a header row must name \
                     the columns, e.g. file,lat,lon)",
                    cols[1], cols[2]
                )));
            };
            let position = GeoPoint::from_degrees(lat, lon).map_err(|e| bad(e.to_string()))?;
            let given = cols.get(3).filter(|c| !c.is_empty());
            match explicit_ids {
                None => explicit_ids = Some((given.is_some(), line_no)),
                Some((has, first)) if has != given.is_some() => {
                    return Err(bad(format!(
                        "tile_id is given on some rows only (line {first} {}, this line {}): \
                         give it on every row or on none",
                        if has { "has one" } else { "has none" },
                        if has { "has none" } else { "has one" },
                    )))
                }
                Some(_) => {}
            }
            let tile_id = match given {
                Some(c) => c
                    .parse::<u32>()
                    .map_err(|_| bad(format!("tile_id `{c}` is not a u32")))?,
                None => out.len() as u32,
            };
            if let Some(first) = ids.insert(tile_id, line_no) {
                return Err(bad(format!("tile_id {tile_id} is also on line {first}")));
            }
            if let Some(first) = files.insert(cols[0].to_owned(), line_no) {
                return Err(bad(format!("file {} is also on line {first}", cols[0])));
            }
            let path = dir.join(cols[0]);
            if !path.is_file() {
                return Err(EvalError::MissingFile(path));
            }
            out.push(Item {
                location: cols[0].to_owned(),
                tile_id,
                position,
                path,
                height_m: None,
            });
        }
        if out.is_empty() {
            return Err(EvalError::BadInput(format!(
                "{}: no tiles listed",
                csv.display()
            )));
        }
        Ok(out)
    }

    /// Queries whose location has no gallery tile: the metrics cannot score them (they
    /// have no correct answer), so callers report them rather than silently dropping
    /// them from the counts.
    pub fn unscorable_queries(&self) -> Vec<&Item> {
        let places: std::collections::HashSet<&str> =
            self.gallery.iter().map(|g| g.location.as_str()).collect();
        self.queries
            .iter()
            .filter(|q| !places.contains(q.location.as_str()))
            .collect()
    }

    /// Keeps every `n`-th query (n ≥ 1), for quicker runs.
    pub fn every_nth_query(&mut self, n: usize) {
        let n = n.max(1);
        self.queries = std::mem::take(&mut self.queries)
            .into_iter()
            .step_by(n)
            .collect();
    }

    /// Centre of the gallery's bounding box (the table's reference point).
    pub fn gallery_centre(&self) -> GeoPoint {
        centre(&self.gallery)
    }
}

/// Whether the first row of a coordinates CSV is a header: its latitude and longitude
/// columns are names (`lat`/`latitude`, `lon`/`lng`/`long`/`longitude`), not a typo
/// in the first data row.
fn is_header_row(cols: &[&str]) -> bool {
    let named = |c: Option<&&str>, names: &[&str]| {
        c.is_some_and(|c| names.iter().any(|n| c.eq_ignore_ascii_case(n)))
    };
    named(cols.get(1), &["lat", "latitude"])
        && named(cols.get(2), &["lon", "lng", "long", "longitude"])
}

/// Centre of the bounding box of `items` (the default table reference).
pub fn centre(items: &[Item]) -> GeoPoint {
    centre_of(items.iter().map(|it| it.position))
}

/// Centre of the bounding box of `points`, at 1e-7° (the origin if there are none).
pub fn centre_of(points: impl IntoIterator<Item = GeoPoint>) -> GeoPoint {
    let (mut lo_lat, mut hi_lat, mut lo_lon, mut hi_lon) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    let mut any = false;
    for p in points {
        any = true;
        lo_lat = lo_lat.min(p.lat_e7());
        hi_lat = hi_lat.max(p.lat_e7());
        lo_lon = lo_lon.min(p.lon_e7());
        hi_lon = hi_lon.max(p.lon_e7());
    }
    if !any {
        return GeoPoint::default();
    }
    let mid = |a: i32, b: i32| ((a as i64 + b as i64) / 2) as i32;
    GeoPoint::from_e7(mid(lo_lat, hi_lat), mid(lo_lon, hi_lon)).unwrap_or_default()
}
