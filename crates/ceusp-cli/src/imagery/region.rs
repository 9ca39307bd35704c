//! Region shards: an area too large for one board's flash is split into square cells of
//! the ground grid, each a table within the flash budget, encoded independently and
//! merged back.
//!
//! ```text
//! plan (manifest.json + projection.bin) ─▶ build-table --shard I/N  (× N, any machines) ─▶ merge-tables
//! ```
//!
//! A PCA codec's projection is fitted once, in `plan`, on an evenly spaced sample of the
//! region's crops, and every shard uses it: shards of one region share one code space,
//! so their entries merge without re-encoding, and the merge equals a single build over
//! the manifest, byte for byte.

use std::path::{Path, PathBuf};

use ceusp_edge::table::{format, Codec, Gallery, PcaParams, TableBuilder, TableMeta, TableView};
use ceusp_encoder::Encoder;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::build::{build_descriptors, Checkpoint};
use super::grid::{plan_grid, Area, GridPlan, PlannedTile};
use super::source::Imagery;
use super::ImageryError;
use crate::eval::{self, TableCodec};

/// The manifest's format tag.
pub const MANIFEST_FORMAT: &str = "ceusp-region/1";
/// Crops encoded to fit a region's projection, at most.
pub const PROJECTION_SAMPLE: usize = 2048;

/// What a region was planned on: the imagery's georeferencing (not its path, so shards
/// can run where the file is mounted elsewhere).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageryId {
    /// The CRS's EPSG code.
    pub epsg: u32,
    /// Pixel → map: `[x0, y0, sx, sy]`.
    pub affine: [f64; 4],
    /// The pixels with imagery: `[x0, y0, x1, y1]`.
    pub extent: [i64; 4],
}

impl ImageryId {
    /// The identity of `src`.
    pub fn of(src: &dyn Imagery) -> ImageryId {
        let g = src.georef();
        let e = g.extent;
        ImageryId {
            epsg: g.crs.epsg(),
            affine: [g.affine.x0, g.affine.y0, g.affine.sx, g.affine.sy],
            extent: [e.x0, e.y0, e.x1, e.y1],
        }
    }
}

/// The region's shared projection file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProjectionRef {
    /// File name, next to the manifest.
    pub file: String,
    /// Its SHA-256.
    pub sha256: String,
    /// Crops it was fitted on.
    pub sample_tiles: usize,
}

/// One shard: a square cell of the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardCell {
    /// Its index, `I` of `--shard I/N`.
    pub index: usize,
    /// The cell's indices `(column, row)` counted east and south from the area's
    /// north-west grid point `(i0, j0)`: grid point `(i, j)` is in cell
    /// `((i − i0).div_euclid(cell_steps), (j0 − j).div_euclid(cell_steps))`.
    pub cell: (i64, i64),
    /// Crops planned in it.
    pub tiles: usize,
    /// Latitude/longitude bounds of its crop centres: `[lat_min, lon_min, lat_max, lon_max]`.
    pub bounds: [f64; 4],
    /// The largest table it can make (every planned crop encoded), bytes.
    pub max_image_bytes: usize,
    /// CRC-32 of its tile list (id, lat·1e7, lon·1e7, little-endian): a shard build
    /// checks that it encodes what was planned.
    pub crc32: u32,
}

/// A planned region (`manifest.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// The encoder model's SHA-256 (hex).
    pub model_sha256: String,
    /// The codec name (`int8`, `pcaN`, `pcawN`).
    pub codec: String,
    /// The model's descriptor dimension.
    pub descriptor_dim: usize,
    /// The imagery planned on.
    pub imagery: ImageryId,
    /// The area's polygons, rings of `(lat, lon)`.
    pub area: Vec<Vec<Vec<(f64, f64)>>>,
    /// Grid step, metres.
    pub spacing_m: f64,
    /// Crop ground side, metres.
    pub tile_m: f64,
    /// Flash budget per shard table, bytes.
    pub flash_budget_bytes: usize,
    /// Cell side, grid steps.
    pub cell_steps: i64,
    /// The shared projection (PCA codecs).
    pub projection: Option<ProjectionRef>,
    /// The shards, north to south, west to east.
    pub shards: Vec<ShardCell>,
}

/// How to plan a region.
#[derive(Clone, Debug)]
pub struct RegionSpec {
    /// The area.
    pub area: Area,
    /// Grid step, metres.
    pub spacing_m: f64,
    /// Crop side, metres.
    pub tile_m: f64,
    /// The codec.
    pub codec: TableCodec,
    /// Flash budget per shard, bytes.
    pub flash_budget_bytes: usize,
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn tiles_crc(tiles: &[PlannedTile]) -> u32 {
    let mut d = format::CRC.digest();
    for t in tiles {
        d.update(&t.tile_id.to_le_bytes());
        d.update(&t.centre.lat_e7().to_le_bytes());
        d.update(&t.centre.lon_e7().to_le_bytes());
    }
    d.finalize()
}

/// The table layout of `codec` for `dim`-d descriptors: `(codec, code length, params bytes)`.
fn layout(codec: TableCodec, dim: usize) -> Result<(Codec, usize, usize), ImageryError> {
    let (c, code_len) = match codec {
        TableCodec::Int8 => (Codec::Int8, dim),
        TableCodec::Pca { dims, .. } => (Codec::PcaInt8, dims),
    };
    let params = format::params_len(c, dim, code_len)
        .ok_or_else(|| ImageryError::BadParameter(format!("codec {} for {dim}-d", codec.name())))?;
    Ok((c, code_len, params))
}

/// The cell side, in grid steps, whose full cell fits `budget`.
fn cell_steps(codec: TableCodec, dim: usize, budget: usize) -> Result<(i64, usize), ImageryError> {
    let (_, code_len, params) = layout(codec, dim)?;
    let stride = format::entry_stride(code_len);
    let fits = |n: usize| format::image_len(params, stride, n).is_some_and(|b| b <= budget);
    if !fits(1) {
        return Err(ImageryError::ShardOverBudget {
            budget,
            needed: format::image_len(params, stride, 1).unwrap_or(usize::MAX),
        });
    }
    let mut k = 1i64;
    while fits(((k + 1) * (k + 1)) as usize) && k < 1 << 15 {
        k += 1;
    }
    Ok((
        k,
        format::image_len(params, stride, (k * k) as usize).unwrap_or(budget),
    ))
}

/// The plan's tiles grouped into cells of `k` steps, in manifest order.
fn cells(plan: &GridPlan, k: i64) -> Vec<((i64, i64), Vec<PlannedTile>)> {
    let (i0, j0) = plan.north_west;
    let mut map = std::collections::BTreeMap::<(i64, i64), Vec<PlannedTile>>::new();
    for t in &plan.tiles {
        let (col, row) = ((t.grid.0 - i0).div_euclid(k), (j0 - t.grid.1).div_euclid(k));
        // Rows first: north to south, then west to east, the grid's own order.
        map.entry((row, col)).or_default().push(*t);
    }
    map.into_iter()
        .map(|((row, col), v)| ((col, row), v))
        .collect()
}

/// Plans a region: the grid, its cells within the flash budget, and (PCA codecs) the
/// shared projection fitted on up to [`PROJECTION_SAMPLE`] evenly spaced crops. Writes
/// `dir/manifest.json` and `dir/projection.bin`; the sample's encoding resumes from
/// `dir/sample.ckpt`.
pub fn plan_region(
    src: &mut dyn Imagery,
    encoder: &Encoder,
    model_sha256: [u8; 32],
    spec: &RegionSpec,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, ImageryError> {
    let dim = encoder.contract().descriptor_dim;
    let (k, _) = cell_steps(spec.codec, dim, spec.flash_budget_bytes)?;
    let plan = plan_grid(src.georef(), &spec.area, spec.spacing_m, spec.tile_m)?;
    std::fs::create_dir_all(dir).map_err(|e| ImageryError::io(dir, e))?;
    let (_, code_len, params) = layout(spec.codec, dim)?;
    let stride = format::entry_stride(code_len);
    let shards: Vec<ShardCell> = cells(&plan, k)
        .into_iter()
        .enumerate()
        .map(|(index, (cell, tiles))| {
            let b = tiles.iter().fold(
                [
                    f64::INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::NEG_INFINITY,
                ],
                |b, t| {
                    let (la, lo) = (t.centre.lat_deg(), t.centre.lon_deg());
                    [b[0].min(la), b[1].min(lo), b[2].max(la), b[3].max(lo)]
                },
            );
            ShardCell {
                index,
                cell,
                tiles: tiles.len(),
                bounds: b,
                max_image_bytes: format::image_len(params, stride, tiles.len())
                    .unwrap_or(usize::MAX),
                crc32: tiles_crc(&tiles),
            }
        })
        .collect();
    let projection = match spec.codec {
        TableCodec::Int8 => None,
        TableCodec::Pca { .. } => {
            let step = plan.tiles.len().div_ceil(PROJECTION_SAMPLE).max(1);
            let sample = GridPlan {
                tiles: plan.tiles.iter().step_by(step).copied().collect(),
                ..plan.clone()
            };
            let ckpt = Checkpoint::new(
                &dir.join("sample.ckpt"),
                model_sha256,
                &src.describe(),
                &sample,
                encoder.contract().size,
                dim,
            );
            let n = sample.tiles.len();
            let out = build_descriptors(src, &sample, encoder, &ckpt, None, false, &|k| {
                progress(k, n)
            })?;
            let params = eval::fit_projection(&out.descriptors, spec.codec)
                .map_err(ImageryError::Table)?
                .ok_or_else(|| ImageryError::BadParameter("no projection fitted".into()))?;
            let bytes = params.to_bytes();
            let path = dir.join("projection.bin");
            crate::fsio::write_atomic(&path, &bytes)
                .map_err(|e| ImageryError::io(&path, std::io::Error::other(e.to_string())))?;
            std::fs::remove_file(&ckpt.path).ok();
            Some(ProjectionRef {
                file: "projection.bin".into(),
                sha256: hex(&Sha256::digest(&bytes)),
                sample_tiles: out.descriptors.len(),
            })
        }
    };
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        model_sha256: hex(&model_sha256),
        codec: spec.codec.name(),
        descriptor_dim: dim,
        imagery: ImageryId::of(src),
        area: spec.area.polygons.clone(),
        spacing_m: spec.spacing_m,
        tile_m: spec.tile_m,
        flash_budget_bytes: spec.flash_budget_bytes,
        cell_steps: k,
        projection,
        shards,
    };
    let path = dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).unwrap_or_default();
    crate::fsio::write_atomic(&path, text.as_bytes())
        .map_err(|e| ImageryError::io(&path, std::io::Error::other(e.to_string())))?;
    Ok(manifest)
}

/// A manifest read back with its projection, checked.
#[derive(Clone, Debug)]
pub struct Region {
    /// The manifest.
    pub manifest: Manifest,
    /// The codec.
    pub codec: TableCodec,
    /// The shared projection (PCA codecs).
    pub projection: Option<PcaParams>,
    /// Where it was read from.
    pub path: PathBuf,
}

impl Region {
    /// Reads `manifest.json` and the projection beside it (SHA-256 checked).
    pub fn load(path: &Path) -> Result<Region, ImageryError> {
        let bad = |why: String| ImageryError::BadManifest {
            path: path.to_path_buf(),
            why,
        };
        let text = std::fs::read_to_string(path).map_err(|e| ImageryError::io(path, e))?;
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if manifest.format != MANIFEST_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {MANIFEST_FORMAT:?}",
                manifest.format
            )));
        }
        let codec = TableCodec::parse(&manifest.codec).map_err(bad)?;
        let projection = match (&manifest.projection, codec) {
            (None, TableCodec::Int8) => None,
            (Some(p), TableCodec::Pca { dims, .. }) => {
                let file = path.parent().unwrap_or(Path::new(".")).join(&p.file);
                let bytes = std::fs::read(&file).map_err(|e| ImageryError::io(&file, e))?;
                if hex(&Sha256::digest(&bytes)) != p.sha256 {
                    return Err(bad(format!(
                        "{} does not match its SHA-256",
                        file.display()
                    )));
                }
                Some(
                    PcaParams::from_bytes(&bytes, manifest.descriptor_dim, dims)
                        .map_err(|e| bad(format!("{}: {e}", file.display())))?,
                )
            }
            _ => return Err(bad("the codec and the projection disagree".into())),
        };
        Ok(Region {
            manifest,
            codec,
            projection,
            path: path.to_path_buf(),
        })
    }

    /// The crops of shard `index` (or of the whole region), re-planned on `src` and
    /// checked against the manifest (imagery, model, each cell's tile CRC).
    pub fn plan(
        &self,
        src: &dyn Imagery,
        model_sha256: [u8; 32],
        shard: Option<(usize, usize)>,
    ) -> Result<GridPlan, ImageryError> {
        let m = &self.manifest;
        let bad = |why: String| ImageryError::BadManifest {
            path: self.path.clone(),
            why,
        };
        if hex(&model_sha256) != m.model_sha256 {
            return Err(ImageryError::ModelMismatch {
                what: format!(
                    "the region {} was planned with model {}",
                    self.path.display(),
                    m.model_sha256
                ),
            });
        }
        if ImageryId::of(src) != m.imagery {
            return Err(bad(format!(
                "planned on other imagery ({:?}), given {}",
                m.imagery,
                src.describe()
            )));
        }
        if let Some((i, n)) = shard {
            if n != m.shards.len() || i >= n {
                return Err(bad(format!(
                    "--shard {i}/{n}: the region has {} shards (0..{})",
                    m.shards.len(),
                    m.shards.len()
                )));
            }
        }
        let area = Area {
            polygons: m.area.clone(),
        };
        let plan = plan_grid(src.georef(), &area, m.spacing_m, m.tile_m)?;
        let cells = cells(&plan, m.cell_steps);
        if cells.len() != m.shards.len() {
            return Err(bad(format!(
                "{} cells re-planned, the manifest lists {}",
                cells.len(),
                m.shards.len()
            )));
        }
        for ((cell, tiles), s) in cells.iter().zip(&m.shards) {
            if *cell != s.cell || tiles_crc(tiles) != s.crc32 {
                return Err(bad(format!(
                    "shard {} re-plans to other tiles (CRC mismatch)",
                    s.index
                )));
            }
        }
        let tiles = match shard {
            Some((i, _)) => cells[i].1.clone(),
            None => plan.tiles.clone(),
        };
        Ok(GridPlan { tiles, ..plan })
    }
}

/// Joins shard tables (any order) into one: same model, codec, descriptor dimension and
/// projection required; entries copied as they are, in tile-id order; the reference is
/// the centre of all entries and the creation time `SOURCE_DATE_EPOCH` or now.
pub fn merge_tables(images: &[(PathBuf, Vec<u8>)]) -> Result<Vec<u8>, ImageryError> {
    let views = images
        .iter()
        .map(|(p, b)| {
            TableView::parse(b).map_err(|e| ImageryError::MergeMismatch {
                path: p.clone(),
                what: format!("not a valid table: {e}"),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let (first_path, first) = match (images.first(), views.first()) {
        (Some((p, _)), Some(v)) => (p, v),
        _ => {
            return Err(ImageryError::BadParameter(
                "merge-tables needs at least one table".into(),
            ))
        }
    };
    for ((p, _), v) in images.iter().zip(&views).skip(1) {
        let differs = |what: &str| ImageryError::MergeMismatch {
            path: p.clone(),
            what: format!("{what} differs from {}'s", first_path.display()),
        };
        if v.meta().model_sha256 != first.meta().model_sha256 {
            return Err(ImageryError::ModelMismatch {
                what: format!(
                    "{} and {} come from different models",
                    p.display(),
                    first_path.display()
                ),
            });
        }
        if v.meta().codec != first.meta().codec || v.code_len() != first.code_len() {
            return Err(differs("the codec"));
        }
        if v.descriptor_dim() != first.descriptor_dim() {
            return Err(differs("the descriptor dimension"));
        }
        if v.codec_params() != first.codec_params() {
            return Err(differs("the projection"));
        }
    }
    let mut entries: Vec<_> = views.iter().flat_map(|v| v.iter()).collect();
    entries.sort_by_key(|e| e.tile_id);
    let mut meta = TableMeta::new(eval::centre_of(entries.iter().map(|e| e.position)));
    meta.model_sha256 = first.meta().model_sha256;
    meta.created_unix_s = eval::created_unix_s();
    let mut b = match first.projection() {
        None => TableBuilder::new(meta, first.descriptor_dim()),
        Some(_) => {
            let p = PcaParams::from_bytes(
                first.codec_params(),
                first.descriptor_dim(),
                first.code_len(),
            )
            .map_err(|e| ImageryError::Table(e.into()))?;
            TableBuilder::with_pca(meta, p)
        }
    };
    for e in entries {
        b.push_encoded(e).map_err(|e| match e {
            ceusp_edge::table::TableError::DuplicateTile(id) => ImageryError::MergeMismatch {
                path: first_path.clone(),
                what: format!("tile id {id} is in two of the tables"),
            },
            e => ImageryError::Table(e.into()),
        })?;
    }
    b.build().map_err(|e| ImageryError::Table(e.into()))
}
