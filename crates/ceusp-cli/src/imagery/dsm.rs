//! Surface models (DSM): a single-band GeoTIFF of heights beside the orthophoto, read
//! whole and sampled around a place in local metres; and the writer the sim uses.
//!
//! Samples may be 32/64-bit float or 8/16/32-bit integers (metres); the GDAL nodata value
//! and non-finite samples are unknown heights. Any EPSG CRS the orthophoto reader takes.

use std::path::{Path, PathBuf};

use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use tiff::decoder::DecodingResult;
use tiff::encoder::{colortype, TiffEncoder};
use tiff::tags::Tag;

use super::geotiff::{gdal_nodata, open_georeferenced};
use super::source::{Affine, Georef, PixelRect};
use super::ImageryError;

/// Offset used to linearise the CRS about a place, metres: over a view's few hundred
/// metres a projection is affine to far below a DSM cell.
const LINEARISE_M: f64 = 100.0;

/// A surface model held in memory.
pub struct Dsm {
    path: PathBuf,
    georef: Georef,
    width: usize,
    height: usize,
    heights: Vec<f32>,
}

impl Dsm {
    /// Reads a single-band GeoTIFF of heights.
    pub fn open(path: &Path) -> Result<Dsm, ImageryError> {
        let (mut decoder, affine, crs) = open_georeferenced(path)?;
        let tiff = |e| ImageryError::tiff(path, e);
        let unsupported = |reason: String| ImageryError::UnsupportedImage {
            path: path.to_path_buf(),
            reason,
        };
        let samples = decoder
            .find_tag_unsigned::<u16>(Tag::SamplesPerPixel)
            .map_err(tiff)?
            .unwrap_or(1);
        if samples != 1 {
            return Err(unsupported(format!(
                "{samples} samples per pixel; a height model has one band"
            )));
        }
        let nodata = match gdal_nodata(&mut decoder).map_err(tiff)? {
            Some(s) => Some(
                s.parse::<f64>()
                    .map_err(|_| unsupported(format!("GDAL nodata {s:?} is not a number")))?,
            ),
            None => None,
        };
        let (w, h) = decoder.dimensions().map_err(tiff)?;
        let values: Vec<f64> = match decoder.read_image().map_err(tiff)? {
            DecodingResult::F32(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::F64(v) => v,
            DecodingResult::U8(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::I8(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::U16(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::I16(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::U32(v) => v.into_iter().map(f64::from).collect(),
            DecodingResult::I32(v) => v.into_iter().map(f64::from).collect(),
            _ => return Err(unsupported("64-bit integer or half-float samples".into())),
        };
        let (width, height) = (w as usize, h as usize);
        if values.len() != width * height {
            return Err(unsupported(format!(
                "{} samples for {width} × {height} pixels",
                values.len()
            )));
        }
        let heights = values
            .into_iter()
            .map(|v| {
                if !v.is_finite() || nodata.is_some_and(|n| v == n) {
                    f32::NAN
                } else {
                    v as f32
                }
            })
            .collect();
        Ok(Dsm {
            path: path.to_path_buf(),
            georef: Georef {
                affine,
                crs,
                extent: PixelRect {
                    x0: 0,
                    y0: 0,
                    x1: w as i64,
                    y1: h as i64,
                },
            },
            width,
            height,
            heights,
        })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its georeferencing.
    pub fn georef(&self) -> &Georef {
        &self.georef
    }

    /// The model about `centre`: heights at points given in metres east/north of it
    /// (the CRS linearised there). `None` where the CRS cannot project `centre`.
    pub fn around(&self, centre: GeoPoint) -> Option<SurfaceAt<'_>> {
        let frame = LocalFrame::new(centre);
        let px = |east_m: f64, north_m: f64| {
            let g = frame.to_geo(LocalPoint { east_m, north_m });
            self.georef.to_pixel(g.lat_deg(), g.lon_deg())
        };
        let p0 = px(0.0, 0.0)?;
        let pe = px(LINEARISE_M, 0.0)?;
        let pn = px(0.0, LINEARISE_M)?;
        let per_m = |p: (f64, f64)| ((p.0 - p0.0) / LINEARISE_M, (p.1 - p0.1) / LINEARISE_M);
        let (de, dn) = (per_m(pe), per_m(pn));
        // Ground metres per pixel: the square root of a pixel's area.
        let det = (de.0 * dn.1 - de.1 * dn.0).abs();
        let spacing_m = 1.0 / det.sqrt();
        (spacing_m.is_finite() && spacing_m > 0.0).then_some(SurfaceAt {
            dsm: self,
            p0,
            de,
            dn,
            spacing_m,
        })
    }

    /// Bilinear height between pixel centres at continuous pixel (x, y).
    fn at_pixel(&self, x: f64, y: f64) -> Option<f32> {
        ceusp_edge::rectify::bilinear(&self.heights, self.width, self.height, x - 0.5, y - 0.5)
            .map(|h| h as f32)
    }
}

/// A [`Dsm`] about one place ([`Dsm::around`]).
pub struct SurfaceAt<'a> {
    dsm: &'a Dsm,
    p0: (f64, f64),
    de: (f64, f64),
    dn: (f64, f64),
    spacing_m: f64,
}

impl SurfaceAt<'_> {
    /// The height `east_m`/`north_m` metres from the place (`None`: outside or unknown).
    pub fn height(&self, east_m: f64, north_m: f64) -> Option<f32> {
        let x = self.p0.0 + east_m * self.de.0 + north_m * self.dn.0;
        let y = self.p0.1 + east_m * self.de.1 + north_m * self.dn.1;
        self.dsm.at_pixel(x, y)
    }

    /// The model's ground resolution there, metres per pixel.
    pub fn spacing_m(&self) -> f64 {
        self.spacing_m
    }
}

/// Writes `heights` (`width`×`height`, row 0 the northernmost, NaN for unknown) as a
/// float GeoTIFF in EPSG:4326 whose pixel corner (0, 0) is at (`lon0`, `lat0`) and whose
/// pixels are `dlon`×`dlat` degrees; atomically (a failure leaves any old file).
pub fn write_dsm(
    path: &Path,
    heights: &[f32],
    (width, height): (u32, u32),
    (lon0, lat0): (f64, f64),
    (dlon, dlat): (f64, f64),
) -> Result<(), ImageryError> {
    if heights.len() != width as usize * height as usize || width == 0 || height == 0 {
        return Err(ImageryError::BadParameter(format!(
            "{} heights for a {width} × {height} model",
            heights.len()
        )));
    }
    let affine = Affine {
        x0: lon0,
        y0: lat0,
        sx: dlon,
        sy: -dlat,
    };
    affine.check().map_err(ImageryError::BadParameter)?;
    let fail = |reason: String| ImageryError::Tiff {
        path: path.to_path_buf(),
        reason,
    };
    let mut bytes = std::io::Cursor::new(Vec::new());
    {
        let mut enc = TiffEncoder::new(&mut bytes).map_err(|e| fail(e.to_string()))?;
        let mut img = enc
            .new_image::<colortype::Gray32Float>(width, height)
            .map_err(|e| fail(e.to_string()))?;
        let tags: [(Tag, Vec<f64>); 2] = [
            (Tag::ModelPixelScaleTag, vec![dlon, dlat, 0.0]),
            (Tag::ModelTiepointTag, vec![0.0, 0.0, 0.0, lon0, lat0, 0.0]),
        ];
        for (tag, v) in &tags {
            img.encoder()
                .write_tag(*tag, v.as_slice())
                .map_err(|e| fail(e.to_string()))?;
        }
        // GeoKeys: geographic model, pixel-is-area, EPSG:4326.
        let keys: [u16; 16] = [1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, 4326];
        img.encoder()
            .write_tag(Tag::GeoKeyDirectoryTag, &keys[..])
            .map_err(|e| fail(e.to_string()))?;
        img.encoder()
            .write_tag(Tag::GdalNodata, "nan")
            .map_err(|e| fail(e.to_string()))?;
        img.write_data(heights).map_err(|e| fail(e.to_string()))?;
    }
    crate::fsio::write_atomic(path, &bytes.into_inner()).map_err(|e| fail(e.to_string()))
}

/// A sim dataset's surface model ([`ceusp_sim::render::SurfaceModel`], the drone
/// vintage) as a [`write_dsm`] GeoTIFF at `spacing_m`: the sim's equirectangular frame
/// makes its metre grid a degree grid.
pub fn write_sim_dsm(
    spec: &ceusp_sim::DatasetSpec,
    spacing_m: f64,
    path: &Path,
) -> Result<(), ImageryError> {
    if !(spacing_m.is_finite() && spacing_m > 0.0 && spacing_m <= spec.area_m / 2.0) {
        return Err(ImageryError::BadParameter(format!(
            "surface model spacing {spacing_m} m: want > 0 and at most half the world"
        )));
    }
    let world = ceusp_sim::world::World::generate(spec.world_config());
    let cache = ceusp_sim::render::TileCache::with_style(&world, spec.ortho, &spec.appearance());
    let model = cache
        .scene(ceusp_sim::appearance::Vintage::Drone)
        .surface_model(spec.area_m, spacing_m);
    let georef = spec.georef();
    let (sw, ne) = (
        georef.to_geo(0.0, 0.0),
        georef.to_geo(spec.area_m, spec.area_m),
    );
    let per_m = (
        (ne.lon_deg() - sw.lon_deg()) / spec.area_m,
        (ne.lat_deg() - sw.lat_deg()) / spec.area_m,
    );
    write_dsm(
        path,
        &model.heights,
        (model.cols as u32, model.rows as u32),
        (sw.lon_deg(), ne.lat_deg()),
        (per_m.0 * spacing_m, per_m.1 * spacing_m),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::File;

    /// A 40 × 30 model at 1e-5° (~1.1 × 0.8 m) per pixel near 30° N: a 10 m block in the
    /// middle, one unknown pixel.
    fn model(dir: &Path) -> (PathBuf, GeoPoint) {
        let (w, h) = (40u32, 30u32);
        let mut v = vec![0f32; (w * h) as usize];
        for r in 10..20 {
            for c in 15..25 {
                v[r * w as usize + c] = 10.0;
            }
        }
        v[0] = f32::NAN;
        let path = dir.join("dsm.tif");
        write_dsm(&path, &v, (w, h), (120.0, 30.0), (1e-5, 1e-5)).unwrap();
        // Pixel (20, 15)'s corner: lon 120.0002, lat 29.99985.
        (path, GeoPoint::from_degrees(29.99985, 120.0002).unwrap())
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ceusp-dsm-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_written_model_reads_back_at_the_same_places() {
        let dir = scratch("read");
        let (path, corner) = model(&dir);
        let dsm = Dsm::open(&path).unwrap();
        let at = dsm.around(corner).unwrap();
        // Pixel size: 1e-5° of latitude ≈ 1.11 m, of longitude ≈ 0.96 m at 30° N.
        assert!((at.spacing_m() - (1.1119 * 0.9630f64).sqrt()).abs() < 0.01);
        assert_eq!(at.height(0.0, 0.0), Some(10.0), "inside the block");
        assert_eq!(at.height(-15.0, 0.0), Some(0.0), "west of it");
        assert_eq!(at.height(0.0, 500.0), None, "outside the model");
        // Half way across the block's west edge (between pixel centres 14 and 15).
        let edge = at.height(-5.0 * 0.963, -0.5 * 1.112).unwrap();
        assert!((edge - 5.0).abs() < 0.2, "{edge}");
        // The unknown pixel (0, 0): its neighbourhood has no height.
        let nw = GeoPoint::from_degrees(29.999995, 120.000005).unwrap();
        assert_eq!(dsm.around(nw).unwrap().height(0.0, 0.0), None);
    }

    #[test]
    fn bad_models_are_typed_errors_and_leave_the_old_file() {
        let dir = scratch("bad");
        let (path, _) = model(&dir);
        let before = std::fs::read(&path).unwrap();
        let e = write_dsm(&path, &[0.0; 5], (2, 2), (0.0, 0.0), (1.0, 1.0)).unwrap_err();
        assert!(matches!(e, ImageryError::BadParameter(_)), "{e}");
        let e = write_dsm(&path, &[0.0; 4], (2, 2), (0.0, 0.0), (0.0, 1.0)).unwrap_err();
        assert!(matches!(e, ImageryError::BadParameter(_)), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), before);
        // An RGB image is not a height model; nor is a file that is no TIFF.
        let rgb = dir.join("rgb.tif");
        let mut enc = TiffEncoder::new(File::create(&rgb).unwrap()).unwrap();
        enc.write_image::<colortype::RGB8>(2, 2, &[0u8; 12])
            .unwrap();
        assert!(matches!(
            Dsm::open(&rgb),
            Err(ImageryError::NoGeoreference { .. } | ImageryError::UnsupportedImage { .. })
        ));
        std::fs::write(dir.join("junk.tif"), b"not a tiff").unwrap();
        assert!(matches!(
            Dsm::open(&dir.join("junk.tif")),
            Err(ImageryError::Tiff { .. })
        ));
        assert!(matches!(
            Dsm::open(&dir.join("missing.tif")),
            Err(ImageryError::Io { .. })
        ));
    }
}
