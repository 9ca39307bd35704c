//! GeoTIFF orthomosaics: the georeferencing tags, and strips or tiles decoded on demand
//! (a bounded cache), so a large mosaic is never decoded whole.

use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use tiff::decoder::{ChunkType, Decoder, DecodingResult, Limits};
use tiff::tags::Tag;
use tiff::ColorType;

use super::source::{Affine, Georef, Imagery, PixelRect, Window};
use super::{Crs, ImageryError};

/// GeoKey ids used here (GeoTIFF 1.1, OGC 19-008r4 §7).
const GT_MODEL_TYPE: u16 = 1024;
const GT_RASTER_TYPE: u16 = 1025;
const GEOGRAPHIC_TYPE: u16 = 2048;
const PROJECTED_CS_TYPE: u16 = 3072;
/// `ModelTypeProjected`, `ModelTypeGeographic`.
const MODEL_PROJECTED: u16 = 1;
const MODEL_GEOGRAPHIC: u16 = 2;
/// `RasterPixelIsPoint`: tie points name pixel centres, not corners.
const RASTER_PIXEL_IS_POINT: u16 = 2;
/// `KvUserDefined`: a CRS spelt out in parameters instead of an EPSG code.
const USER_DEFINED: u16 = 32767;

/// The georeferencing tags of a GeoTIFF, as read (absent ones are `None`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GeoTiffTags {
    /// ModelPixelScaleTag (33550): `(Sx, Sy, Sz)`.
    pub pixel_scale: Option<Vec<f64>>,
    /// ModelTiepointTag (33922): `(I, J, K, X, Y, Z)` per tie point.
    pub tiepoints: Option<Vec<f64>>,
    /// ModelTransformationTag (34264): a row-major 4×4 matrix.
    pub transformation: Option<Vec<f64>>,
    /// GeoKeyDirectoryTag (34735).
    pub geokeys: Option<Vec<u16>>,
}

impl GeoTiffTags {
    /// The tags of an open TIFF.
    pub fn read<R: std::io::Read + std::io::Seek>(
        decoder: &mut Decoder<R>,
    ) -> Result<GeoTiffTags, tiff::TiffError> {
        Ok(GeoTiffTags {
            pixel_scale: f64_tag(decoder, Tag::ModelPixelScaleTag)?,
            tiepoints: f64_tag(decoder, Tag::ModelTiepointTag)?,
            transformation: f64_tag(decoder, Tag::ModelTransformationTag)?,
            geokeys: decoder.find_tag_unsigned_vec::<u16>(Tag::GeoKeyDirectoryTag)?,
        })
    }

    /// The short-valued GeoKeys of the directory (`key → value`).
    fn keys(&self, path: &Path) -> Result<HashMap<u16, u16>, ImageryError> {
        let none = |reason: &str| ImageryError::NoGeoreference {
            path: path.to_path_buf(),
            reason: reason.into(),
        };
        let dir = self
            .geokeys
            .as_deref()
            .ok_or_else(|| none("no GeoKeyDirectoryTag (34735)"))?;
        if dir.len() < 4 || dir[0] != 1 {
            return Err(none("malformed GeoKeyDirectoryTag header"));
        }
        let n = dir[3] as usize;
        let entries = dir
            .get(4..4 + 4 * n)
            .ok_or_else(|| none("GeoKeyDirectoryTag shorter than its key count"))?;
        Ok(entries
            .chunks_exact(4)
            // Location 0: the value is the entry's own last field (a SHORT).
            .filter(|e| e[1] == 0)
            .map(|e| (e[0], e[3]))
            .collect())
    }

    /// The CRS the GeoKeys name.
    pub fn crs(&self, path: &Path) -> Result<Crs, ImageryError> {
        let keys = self.keys(path)?;
        let (key, what) = match keys.get(&GT_MODEL_TYPE) {
            Some(&MODEL_PROJECTED) => (PROJECTED_CS_TYPE, "ProjectedCSTypeGeoKey"),
            Some(&MODEL_GEOGRAPHIC) => (GEOGRAPHIC_TYPE, "GeographicTypeGeoKey"),
            Some(&other) => {
                return Err(ImageryError::UnsupportedCrs {
                    path: Some(path.to_path_buf()),
                    epsg: 0,
                    why: format!("GTModelTypeGeoKey {other} (only projected or geographic)"),
                })
            }
            None => {
                return Err(ImageryError::NoGeoreference {
                    path: path.to_path_buf(),
                    reason: "no GTModelTypeGeoKey".into(),
                })
            }
        };
        match keys.get(&key) {
            Some(&USER_DEFINED) => Err(ImageryError::UnsupportedCrs {
                path: Some(path.to_path_buf()),
                epsg: USER_DEFINED as u32,
                why: format!("{what} is user-defined; reproject to an EPSG CRS (e.g. gdalwarp -t_srs EPSG:4326)"),
            }),
            Some(&code) => Crs::from_epsg(code as u32).map_err(|e| match e {
                ImageryError::UnsupportedCrs { epsg, why, .. } => ImageryError::UnsupportedCrs {
                    path: Some(path.to_path_buf()),
                    epsg,
                    why,
                },
                e => e,
            }),
            None => Err(ImageryError::NoGeoreference {
                path: path.to_path_buf(),
                reason: format!("no {what}"),
            }),
        }
    }

    /// The pixel → map transform, corner-based whatever the raster type.
    pub fn affine(&self, path: &Path) -> Result<Affine, ImageryError> {
        let none = |reason: String| ImageryError::NoGeoreference {
            path: path.to_path_buf(),
            reason,
        };
        let pixel_is_point = self
            .keys(path)
            .ok()
            .and_then(|k| k.get(&GT_RASTER_TYPE).copied())
            == Some(RASTER_PIXEL_IS_POINT);
        let affine = if let Some(m) = &self.transformation {
            if m.len() != 16 {
                return Err(none(format!(
                    "ModelTransformationTag has {} values, not 16",
                    m.len()
                )));
            }
            if m[1] != 0.0 || m[4] != 0.0 {
                return Err(ImageryError::RotatedTransform {
                    path: path.to_path_buf(),
                });
            }
            Affine {
                x0: m[3],
                y0: m[7],
                sx: m[0],
                sy: m[5],
            }
        } else {
            let scale = self.pixel_scale.as_deref().ok_or_else(|| {
                none("neither ModelPixelScaleTag (33550) nor ModelTransformationTag (34264)".into())
            })?;
            let tie = self
                .tiepoints
                .as_deref()
                .ok_or_else(|| none("no ModelTiepointTag (33922)".into()))?;
            if scale.len() < 2 || tie.len() < 6 {
                return Err(none(
                    "ModelPixelScaleTag or ModelTiepointTag too short".into(),
                ));
            }
            if tie.len() > 6 {
                return Err(none(
                    "several tie points without a single transform (ground control points); \
                     warp the raster first"
                        .into(),
                ));
            }
            // Tie point: raster (I, J) ↔ model (X, Y); rows go south (Y decreases).
            Affine {
                x0: tie[3] - tie[0] * scale[0],
                y0: tie[4] + tie[1] * scale[1],
                sx: scale[0],
                sy: -scale[1],
            }
        };
        // PixelIsPoint: the transform maps pixel centres; shift it to corners.
        let affine = if pixel_is_point {
            Affine {
                x0: affine.x0 - 0.5 * affine.sx,
                y0: affine.y0 - 0.5 * affine.sy,
                ..affine
            }
        } else {
            affine
        };
        affine.check().map_err(none)?;
        Ok(affine)
    }
}

/// A GeoTIFF opened for windowed reads.
pub struct GeoTiff {
    path: PathBuf,
    decoder: Decoder<BufReader<File>>,
    georef: Georef,
    samples: usize,
    alpha: bool,
    nodata: Option<u8>,
    chunk_w: u32,
    chunk_h: u32,
    chunks_across: u32,
    chunk_count: u32,
    cache: HashMap<u32, std::rc::Rc<Vec<u8>>>,
    order: VecDeque<u32>,
    cache_bytes: usize,
    budget_bytes: usize,
}

/// A TIFF opened for decoding, with the pixel → map transform and CRS of its GeoTIFF tags.
pub(super) fn open_georeferenced(
    path: &Path,
) -> Result<(Decoder<BufReader<File>>, Affine, Crs), ImageryError> {
    let file = File::open(path).map_err(|e| ImageryError::io(path, e))?;
    let tiff = |e| ImageryError::tiff(path, e);
    let mut decoder = Decoder::new(BufReader::new(file))
        .map_err(tiff)?
        .with_limits(Limits::default());
    let tags = GeoTiffTags::read(&mut decoder).map_err(tiff)?;
    let affine = tags.affine(path)?;
    let crs = tags.crs(path)?;
    Ok((decoder, affine, crs))
}

/// Decoded chunks kept, bytes: a few rows of crops of a strip- or tile-organised mosaic.
const CACHE_BUDGET: usize = 256 << 20;

impl GeoTiff {
    /// Opens `path` and reads its georeferencing (nothing else is decoded yet).
    pub fn open(path: &Path) -> Result<GeoTiff, ImageryError> {
        let (mut decoder, affine, crs) = open_georeferenced(path)?;
        let tiff = |e| ImageryError::tiff(path, e);
        let unsupported = |reason: String| ImageryError::UnsupportedImage {
            path: path.to_path_buf(),
            reason,
        };
        let (samples, alpha) = match decoder.colortype().map_err(tiff)? {
            ColorType::Gray(8) => (1, false),
            ColorType::GrayA(8) => (2, true),
            ColorType::RGB(8) => (3, false),
            ColorType::RGBA(8) => (4, true),
            other => {
                return Err(unsupported(format!(
                    "{other:?} (8-bit grey, RGB or RGBA only)"
                )))
            }
        };
        if decoder
            .find_tag_unsigned::<u16>(Tag::PlanarConfiguration)
            .map_err(tiff)?
            == Some(2)
        {
            return Err(unsupported(
                "planar (separate) samples; rewrite it chunky".into(),
            ));
        }
        let nodata = match gdal_nodata(&mut decoder).map_err(tiff)? {
            Some(s) => Some(
                s.parse::<f64>()
                    .ok()
                    .filter(|v| (0.0..=255.0).contains(v))
                    .ok_or_else(|| {
                        unsupported(format!("GDAL nodata {s:?} is not an 8-bit value"))
                    })? as u8,
            ),
            None => None,
        };
        let (w, h) = decoder.dimensions().map_err(tiff)?;
        let (chunk_w, chunk_h) = decoder.chunk_dimensions();
        if chunk_w == 0 || chunk_h == 0 {
            return Err(unsupported("zero-sized strips or tiles".into()));
        }
        let chunks_across = match decoder.get_chunk_type() {
            ChunkType::Strip => 1,
            ChunkType::Tile => w.div_ceil(chunk_w),
        };
        let chunk_count = chunks_across * h.div_ceil(chunk_h);
        Ok(GeoTiff {
            path: path.to_path_buf(),
            decoder,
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
            samples,
            alpha,
            nodata,
            chunk_w: if chunks_across == 1 { w } else { chunk_w },
            chunk_h,
            chunks_across,
            chunk_count,
            cache: HashMap::new(),
            order: VecDeque::new(),
            cache_bytes: 0,
            budget_bytes: CACHE_BUDGET,
        })
    }

    fn chunk(&mut self, index: u32) -> Result<std::rc::Rc<Vec<u8>>, ImageryError> {
        if let Some(c) = self.cache.get(&index) {
            return Ok(c.clone());
        }
        let data = match self.decoder.read_chunk(index) {
            Ok(DecodingResult::U8(v)) => v,
            Ok(_) => {
                return Err(ImageryError::UnsupportedImage {
                    path: self.path.clone(),
                    reason: "samples are not 8-bit".into(),
                })
            }
            Err(e) => {
                return Err(ImageryError::Tiff {
                    path: self.path.clone(),
                    reason: e.to_string(),
                })
            }
        };
        let data = std::rc::Rc::new(data);
        self.cache_bytes += data.len();
        self.cache.insert(index, data.clone());
        self.order.push_back(index);
        while self.cache_bytes > self.budget_bytes && self.order.len() > 1 {
            if let Some(old) = self.order.pop_front() {
                if let Some(c) = self.cache.remove(&old) {
                    self.cache_bytes -= c.len();
                }
            }
        }
        Ok(data)
    }
}

fn f64_tag<R: std::io::Read + std::io::Seek>(
    d: &mut Decoder<R>,
    tag: Tag,
) -> Result<Option<Vec<f64>>, tiff::TiffError> {
    d.find_tag(tag)?.map(|v| v.into_f64_vec()).transpose()
}

/// The GDAL nodata tag's text (trimmed), if any.
pub(super) fn gdal_nodata<R: std::io::Read + std::io::Seek>(
    d: &mut Decoder<R>,
) -> Result<Option<String>, tiff::TiffError> {
    Ok(match d.find_tag(Tag::GdalNodata)? {
        Some(v) => Some(v.into_string()?.trim_end_matches('\0').trim().to_string()),
        None => None,
    })
}

impl Imagery for GeoTiff {
    fn georef(&self) -> &Georef {
        &self.georef
    }

    fn read(&mut self, rect: PixelRect) -> Result<Window, ImageryError> {
        let mut win = Window::empty(rect);
        let (w, h) = (self.georef.extent.x1, self.georef.extent.y1);
        let (x0, y0) = (rect.x0.max(0), rect.y0.max(0));
        let (x1, y1) = (rect.x1.min(w), rect.y1.min(h));
        if x0 >= x1 || y0 >= y1 {
            return Ok(win);
        }
        let (cw, ch) = (self.chunk_w as i64, self.chunk_h as i64);
        let spp = self.samples;
        for cy in y0 / ch..=(y1 - 1) / ch {
            for cx in x0 / cw..=(x1 - 1) / cw {
                let index = (cy * self.chunks_across as i64 + cx) as u32;
                if index >= self.chunk_count {
                    continue;
                }
                let (dw, dh) = self.decoder.chunk_data_dimensions(index);
                let data = self.chunk(index)?;
                let (ox, oy) = (cx * cw, cy * ch);
                for y in y0.max(oy)..y1.min(oy + dh as i64) {
                    for x in x0.max(ox)..x1.min(ox + dw as i64) {
                        let s = ((y - oy) as usize * dw as usize + (x - ox) as usize) * spp;
                        let Some(px) = data.get(s..s + spp) else {
                            continue;
                        };
                        let rgb = if spp >= 3 {
                            [px[0], px[1], px[2]]
                        } else {
                            [px[0]; 3]
                        };
                        let transparent = self.alpha && px[spp - 1] == 0;
                        let nodata = self.nodata.is_some_and(|v| {
                            px[..spp - self.alpha as usize].iter().all(|&c| c == v)
                        });
                        let k = (y - rect.y0) as usize * rect.width() + (x - rect.x0) as usize;
                        win.rgb[3 * k..3 * k + 3].copy_from_slice(&rgb);
                        win.valid[k] = !(transparent || nodata);
                    }
                }
            }
        }
        Ok(win)
    }

    fn describe(&self) -> String {
        format!(
            "geotiff {} {}x{} {:?}",
            self.path.display(),
            self.georef.extent.x1,
            self.georef.extent.y1,
            self.georef.crs
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(model: u16, key: u16, code: u16) -> Vec<u16> {
        vec![1, 1, 0, 2, GT_MODEL_TYPE, 0, 1, model, key, 0, 1, code]
    }

    #[test]
    fn tie_point_and_scale_give_a_corner_based_transform() {
        let p = Path::new("t.tif");
        let mut t = GeoTiffTags {
            pixel_scale: Some(vec![0.5, 0.25, 0.0]),
            tiepoints: Some(vec![10.0, 20.0, 0.0, 1000.0, 2000.0, 0.0]),
            transformation: None,
            geokeys: Some(keys(MODEL_PROJECTED, PROJECTED_CS_TYPE, 32632)),
        };
        let a = t.affine(p).unwrap();
        assert_eq!(a.to_map(10.0, 20.0), (1000.0, 2000.0));
        assert_eq!(a.to_map(12.0, 24.0), (1001.0, 1999.0));
        assert_eq!(t.crs(p).unwrap().epsg(), 32632);
        // PixelIsPoint: the tie point names the centre of pixel (10, 20).
        t.geokeys = Some(vec![
            1,
            1,
            0,
            3,
            GT_MODEL_TYPE,
            0,
            1,
            1,
            GT_RASTER_TYPE,
            0,
            1,
            2,
            PROJECTED_CS_TYPE,
            0,
            1,
            32632,
        ]);
        let a = t.affine(p).unwrap();
        assert_eq!(a.to_map(10.5, 20.5), (1000.0, 2000.0));
    }

    #[test]
    fn bad_georeferencing_is_a_typed_error() {
        let p = Path::new("t.tif");
        let none = GeoTiffTags::default();
        assert!(matches!(
            none.affine(p),
            Err(ImageryError::NoGeoreference { .. })
        ));
        assert!(matches!(
            none.crs(p),
            Err(ImageryError::NoGeoreference { .. })
        ));
        let mut rotated = vec![0.0; 16];
        rotated[0] = 0.5;
        rotated[1] = 0.1;
        rotated[5] = -0.5;
        let t = GeoTiffTags {
            transformation: Some(rotated),
            geokeys: Some(keys(MODEL_GEOGRAPHIC, GEOGRAPHIC_TYPE, 4326)),
            ..Default::default()
        };
        assert!(matches!(
            t.affine(p),
            Err(ImageryError::RotatedTransform { .. })
        ));
        let user = GeoTiffTags {
            geokeys: Some(keys(MODEL_PROJECTED, PROJECTED_CS_TYPE, USER_DEFINED)),
            ..Default::default()
        };
        assert!(matches!(
            user.crs(p),
            Err(ImageryError::UnsupportedCrs { epsg: 32767, .. })
        ));
        let gcps = GeoTiffTags {
            pixel_scale: Some(vec![1.0, 1.0, 0.0]),
            tiepoints: Some(vec![0.0; 12]),
            ..Default::default()
        };
        assert!(matches!(
            gcps.affine(p),
            Err(ImageryError::NoGeoreference { .. })
        ));
        let truncated = GeoTiffTags {
            geokeys: Some(vec![1, 1, 0, 5, GT_MODEL_TYPE, 0, 1]),
            ..Default::default()
        };
        assert!(matches!(
            truncated.crs(p),
            Err(ImageryError::NoGeoreference { .. })
        ));
    }
}
