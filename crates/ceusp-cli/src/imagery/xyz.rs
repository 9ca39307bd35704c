//! Slippy-map tiles, `DIR/z/x/y.{png,jpg,jpeg}`: Web Mercator (EPSG:3857), tile `(0, 0)` at
//! the north-west corner (the XYZ/Google scheme; TMS folders count rows from the south).

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};

use super::source::{Affine, Georef, Imagery, PixelRect, Window};
use super::{Crs, ImageryError};

/// Half the Web Mercator world's side, metres (π · 6 378 137).
const HALF_WORLD_M: f64 = 20_037_508.342_789_244;
/// Deepest zoom accepted (≈ 0.6 mm per pixel at 256 px tiles).
const MAX_ZOOM: u8 = 30;
/// Decoded tiles kept.
const CACHE_TILES: usize = 256;
const EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// A folder of XYZ tiles at one zoom level.
pub struct XyzTiles {
    dir: PathBuf,
    zoom: u8,
    tile_px: u32,
    georef: Georef,
    /// The tiles present, `(x, y)`.
    present: HashMap<(u32, u32), PathBuf>,
    cache: HashMap<(u32, u32), std::rc::Rc<image::RgbaImage>>,
    order: VecDeque<(u32, u32)>,
}

impl XyzTiles {
    /// Indexes `dir/zoom/*/*` (file names only; tiles are decoded when a crop needs them)
    /// and reads the tile size from the first tile.
    pub fn open(dir: &Path, zoom: u8) -> Result<XyzTiles, ImageryError> {
        let bad = |reason: String| ImageryError::BadTiles {
            dir: dir.to_path_buf(),
            reason,
        };
        if zoom > MAX_ZOOM {
            return Err(bad(format!("zoom {zoom} is beyond {MAX_ZOOM}")));
        }
        let zdir = dir.join(zoom.to_string());
        let cols = std::fs::read_dir(&zdir).map_err(|e| ImageryError::io(&zdir, e))?;
        let n = 1u64 << zoom;
        let mut present = HashMap::new();
        for col in cols {
            let col = col.map_err(|e| ImageryError::io(&zdir, e))?.path();
            let Some(x) = file_number(&col, false) else {
                continue;
            };
            let Ok(rows) = std::fs::read_dir(&col) else {
                continue;
            };
            for row in rows.flatten() {
                let p = row.path();
                if let Some(y) = file_number(&p, true) {
                    if (x as u64) < n && (y as u64) < n {
                        present.insert((x, y), p);
                    }
                }
            }
        }
        let first = present
            .keys()
            .min()
            .copied()
            .ok_or_else(|| bad(format!("no tiles under {}", zdir.display())))?;
        let (tw, th) = image::image_dimensions(&present[&first])
            .map_err(|e| bad(format!("{}: {e}", present[&first].display())))?;
        if tw != th || tw == 0 {
            return Err(bad(format!("tiles must be square, found {tw}×{th}")));
        }
        let bounds = present
            .keys()
            .fold((u32::MAX, u32::MAX, 0, 0), |(a, b, c, d), &(x, y)| {
                (a.min(x), b.min(y), c.max(x), d.max(y))
            });
        let side = n as f64 * tw as f64;
        let m_per_px = 2.0 * HALF_WORLD_M / side;
        Ok(XyzTiles {
            dir: dir.to_path_buf(),
            zoom,
            tile_px: tw,
            georef: Georef {
                affine: Affine {
                    x0: -HALF_WORLD_M,
                    y0: HALF_WORLD_M,
                    sx: m_per_px,
                    sy: -m_per_px,
                },
                crs: Crs::from_epsg(3857)?,
                extent: PixelRect {
                    x0: bounds.0 as i64 * tw as i64,
                    y0: bounds.1 as i64 * tw as i64,
                    x1: (bounds.2 as i64 + 1) * tw as i64,
                    y1: (bounds.3 as i64 + 1) * tw as i64,
                },
            },
            present,
            cache: HashMap::new(),
            order: VecDeque::new(),
        })
    }

    /// Tile size, pixels.
    pub fn tile_px(&self) -> u32 {
        self.tile_px
    }

    fn tile(
        &mut self,
        key: (u32, u32),
    ) -> Result<Option<std::rc::Rc<image::RgbaImage>>, ImageryError> {
        if let Some(t) = self.cache.get(&key) {
            return Ok(Some(t.clone()));
        }
        let Some(path) = self.present.get(&key) else {
            return Ok(None);
        };
        let img = ceusp_encoder::preprocess::load(path)
            .map_err(|e| ImageryError::BadTiles {
                dir: self.dir.clone(),
                reason: e.to_string(),
            })?
            .to_rgba8();
        if img.dimensions() != (self.tile_px, self.tile_px) {
            return Err(ImageryError::BadTiles {
                dir: self.dir.clone(),
                reason: format!(
                    "{} is {}×{}, the other tiles {}×{}",
                    path.display(),
                    img.width(),
                    img.height(),
                    self.tile_px,
                    self.tile_px
                ),
            });
        }
        let img = std::rc::Rc::new(img);
        self.cache.insert(key, img.clone());
        self.order.push_back(key);
        if self.order.len() > CACHE_TILES {
            if let Some(old) = self.order.pop_front() {
                self.cache.remove(&old);
            }
        }
        Ok(Some(img))
    }
}

/// The number of a tile column folder (`x`) or row file (`y.ext`).
fn file_number(p: &Path, file: bool) -> Option<u32> {
    if file {
        let ext = p.extension()?.to_str()?.to_ascii_lowercase();
        if !EXTENSIONS.contains(&ext.as_str()) {
            return None;
        }
        p.file_stem()?.to_str()?.parse().ok()
    } else {
        p.is_dir().then_some(())?;
        p.file_name()?.to_str()?.parse().ok()
    }
}

impl Imagery for XyzTiles {
    fn georef(&self) -> &Georef {
        &self.georef
    }

    fn read(&mut self, rect: PixelRect) -> Result<Window, ImageryError> {
        let mut win = Window::empty(rect);
        let t = self.tile_px as i64;
        let e = self.georef.extent;
        let (x0, y0) = (rect.x0.max(e.x0), rect.y0.max(e.y0));
        let (x1, y1) = (rect.x1.min(e.x1), rect.y1.min(e.y1));
        if x0 >= x1 || y0 >= y1 {
            return Ok(win);
        }
        for ty in y0 / t..=(y1 - 1) / t {
            for tx in x0 / t..=(x1 - 1) / t {
                let key = (tx as u32, ty as u32);
                let Some(tile) = self.tile(key)? else {
                    win.missing_tiles.push(
                        self.dir
                            .join(self.zoom.to_string())
                            .join(tx.to_string())
                            .join(format!("{ty}.*")),
                    );
                    continue;
                };
                for y in y0.max(ty * t)..y1.min((ty + 1) * t) {
                    for x in x0.max(tx * t)..x1.min((tx + 1) * t) {
                        let p = tile.get_pixel((x - tx * t) as u32, (y - ty * t) as u32).0;
                        let k = (y - rect.y0) as usize * rect.width() + (x - rect.x0) as usize;
                        win.rgb[3 * k..3 * k + 3].copy_from_slice(&p[..3]);
                        win.valid[k] = p[3] != 0;
                    }
                }
            }
        }
        Ok(win)
    }

    fn describe(&self) -> String {
        format!(
            "xyz {} z{} {} tiles of {} px",
            self.dir.display(),
            self.zoom,
            self.present.len(),
            self.tile_px
        )
    }
}
