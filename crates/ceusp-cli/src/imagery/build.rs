//! The streaming pass: cut each planned crop, encode it, append its descriptor to a
//! checkpoint; an interrupted run picks up after the last whole record.
//!
//! Checkpoint layout: `CEUSPCK1`, a little-endian `u32` header length, the header (JSON:
//! model SHA-256, imagery, plan digest, descriptor dimension), then one fixed-size record
//! per planned crop in plan order: `u32` plan position, `u8` status, 3 zero bytes,
//! `dim` little-endian `f32` (zeros unless encoded).

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use ceusp_encoder::{preprocess, Encoder, EncoderError};
use image::{DynamicImage, RgbImage};
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use super::crop::{cut_crop, Crop};
use super::grid::{GridPlan, PlannedTile};
use super::source::Imagery;
use super::ImageryError;

const MAGIC: &[u8; 8] = b"CEUSPCK1";
/// Crops cut before each parallel encode and checkpoint append.
const BATCH: usize = 8;

/// One checkpoint record read back: its status and descriptor.
type Record = (u8, Vec<f32>);

const ENCODED: u8 = 0;
const NO_IMAGERY: u8 = 1;
const MISSING_TILES: u8 = 2;
const NO_CONTENT: u8 = 3;

/// Crops left out of the table, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Skipped {
    /// Part of the footprint is nodata, transparent or off the raster.
    pub no_imagery: usize,
    /// The footprint needs XYZ tiles the folder lacks.
    pub missing_tiles: usize,
    /// The crop is flat (the encoder's content check: water, a blank fill).
    pub no_content: usize,
}

/// What the pass produced.
#[derive(Debug)]
pub struct ImageryOutcome {
    /// The encoded crops, in plan order.
    pub tiles: Vec<PlannedTile>,
    /// Their descriptors.
    pub descriptors: Vec<Vec<f32>>,
    /// Crops left out.
    pub skipped: Skipped,
    /// Records taken from the checkpoint instead of encoded this run.
    pub resumed: usize,
}

/// A checkpoint file and the header it must carry.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The file (`OUT.ckpt` by default).
    pub path: PathBuf,
    header: Vec<u8>,
    dim: usize,
}

impl Checkpoint {
    /// The checkpoint of a run: its header binds it to the model, the imagery, the plan
    /// and the crop size.
    pub fn new(
        path: &Path,
        model_sha256: [u8; 32],
        imagery: &str,
        plan: &GridPlan,
        out_px: u32,
        dim: usize,
    ) -> Checkpoint {
        let mut h = Sha256::new();
        for t in &plan.tiles {
            h.update(t.tile_id.to_le_bytes());
            h.update(t.centre.lat_e7().to_le_bytes());
            h.update(t.centre.lon_e7().to_le_bytes());
        }
        h.update(plan.tile_m.to_le_bytes());
        h.update(out_px.to_le_bytes());
        let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
        let header = serde_json::json!({
            "model_sha256": hex(&model_sha256),
            "imagery": imagery,
            "plan_sha256": hex(&h.finalize()),
            "dim": dim,
        })
        .to_string()
        .into_bytes();
        Checkpoint {
            path: path.to_path_buf(),
            header,
            dim,
        }
    }

    fn record_len(&self) -> usize {
        8 + 4 * self.dim
    }

    fn prefix_len(&self) -> u64 {
        (MAGIC.len() + 4 + self.header.len()) as u64
    }

    /// Opens (or creates) the file and reads back its whole records; a torn last record
    /// is cut off. A file of another run is an error and is left as it is.
    fn open(&self) -> Result<(File, Vec<Record>), ImageryError> {
        let io = |e| ImageryError::io(&self.path, e);
        let mismatch = |field: &str| ImageryError::CheckpointMismatch {
            path: self.path.clone(),
            field: field.into(),
        };
        if !self.path.exists() {
            let mut f = File::create(&self.path).map_err(io)?;
            f.write_all(MAGIC).map_err(io)?;
            f.write_all(&(self.header.len() as u32).to_le_bytes())
                .map_err(io)?;
            f.write_all(&self.header).map_err(io)?;
            f.sync_data().map_err(io)?;
            return Ok((f, Vec::new()));
        }
        let mut f = OpenOptions::new()
            .read(true)
            .write(true)
            .open(&self.path)
            .map_err(io)?;
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes).map_err(io)?;
        if bytes.get(..8) != Some(MAGIC.as_slice()) {
            return Err(mismatch("magic"));
        }
        let n = bytes
            .get(8..12)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| mismatch("header"))?;
        if bytes.get(12..12 + n) != Some(self.header.as_slice()) {
            let theirs: serde_json::Value = bytes
                .get(12..12 + n)
                .and_then(|h| serde_json::from_slice(h).ok())
                .unwrap_or_default();
            let ours: serde_json::Value = serde_json::from_slice(&self.header).unwrap_or_default();
            let field = ["model_sha256", "imagery", "plan_sha256", "dim"]
                .into_iter()
                .find(|k| theirs.get(k) != ours.get(k))
                .unwrap_or("header");
            return Err(mismatch(field));
        }
        let body = &bytes[12 + n..];
        let mut records = Vec::new();
        for (i, r) in body.chunks_exact(self.record_len()).enumerate() {
            let pos = u32::from_le_bytes([r[0], r[1], r[2], r[3]]) as usize;
            if pos != i || r[4] > NO_CONTENT {
                break;
            }
            let d = r[8..]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            records.push((r[4], d));
        }
        let keep = self.prefix_len() + (records.len() * self.record_len()) as u64;
        f.set_len(keep).map_err(io)?;
        f.seek(SeekFrom::End(0)).map_err(io)?;
        Ok((f, records))
    }
}

/// Cuts and encodes every crop of `plan` from `src`, resuming from `checkpoint`. With
/// `save_crops`, each encoded crop is also written to `save_crops/tiles/ID.png` (the
/// caller writes the CSV). `strict` turns a missing XYZ tile into an error.
#[allow(clippy::too_many_arguments)]
pub fn build_descriptors(
    src: &mut dyn Imagery,
    plan: &GridPlan,
    encoder: &Encoder,
    checkpoint: &Checkpoint,
    save_crops: Option<&Path>,
    strict: bool,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<ImageryOutcome, ImageryError> {
    let out_px = encoder.contract().size;
    let dim = encoder.contract().descriptor_dim;
    if checkpoint.dim != dim {
        return Err(ImageryError::BadParameter(format!(
            "checkpoint for {}-d descriptors, the model gives {dim}",
            checkpoint.dim
        )));
    }
    if let Some(dir) = save_crops {
        let tiles = dir.join("tiles");
        std::fs::create_dir_all(&tiles).map_err(|e| ImageryError::io(&tiles, e))?;
    }
    let (mut file, mut records) = checkpoint.open()?;
    records.truncate(plan.tiles.len());
    let resumed = records.len();
    // Crops of resumed records that `--save-crops` lacks are cut again (not encoded).
    if let Some(dir) = save_crops {
        for (t, (status, _)) in plan.tiles.iter().zip(&records) {
            let path = crop_path(dir, t.tile_id);
            if *status == ENCODED && !path.exists() {
                if let Crop::Image(img) = cut_crop(src, t.centre, plan.tile_m, out_px)? {
                    save_png(&path, &img)?;
                }
            }
        }
    }
    progress(records.len());
    let mut start = records.len();
    while start < plan.tiles.len() {
        let batch = &plan.tiles[start..(start + BATCH).min(plan.tiles.len())];
        let mut crops = Vec::with_capacity(batch.len());
        for t in batch {
            let crop = cut_crop(src, t.centre, plan.tile_m, out_px)?;
            if strict {
                if let Crop::NoImagery { missing_tiles } = &crop {
                    if let Some(p) = missing_tiles.first() {
                        return Err(ImageryError::MissingTile { path: p.clone() });
                    }
                }
            }
            crops.push(crop);
        }
        let encoded: Vec<Record> = crops
            .into_par_iter()
            .zip(batch.par_iter())
            .map(|(crop, t)| match crop {
                Crop::NoImagery { missing_tiles } if missing_tiles.is_empty() => {
                    Ok((NO_IMAGERY, vec![0.0; dim]))
                }
                Crop::NoImagery { .. } => Ok((MISSING_TILES, vec![0.0; dim])),
                Crop::Image(img) => {
                    let dynamic = DynamicImage::ImageRgb8(img);
                    match preprocess::check_content(&dynamic) {
                        Err(EncoderError::NoContent { .. }) => Ok((NO_CONTENT, vec![0.0; dim])),
                        Err(e) => Err(ImageryError::Encoder(e)),
                        Ok(()) => {
                            let img = dynamic.into_rgb8();
                            let d = encoder.encode_rgb8(img.as_raw())?;
                            if let Some(dir) = save_crops {
                                save_png(&crop_path(dir, t.tile_id), &img)?;
                            }
                            Ok((ENCODED, d))
                        }
                    }
                }
            })
            .collect::<Result<_, ImageryError>>()?;
        let mut buf = Vec::with_capacity(encoded.len() * checkpoint.record_len());
        for (k, (status, d)) in encoded.iter().enumerate() {
            buf.extend_from_slice(&((start + k) as u32).to_le_bytes());
            buf.extend_from_slice(&[*status, 0, 0, 0]);
            for v in d {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        let io = |e| ImageryError::io(&checkpoint.path, e);
        file.write_all(&buf).map_err(io)?;
        file.sync_data().map_err(io)?;
        records.extend(encoded);
        start += batch.len();
        progress(start);
    }
    let mut out = ImageryOutcome {
        tiles: Vec::new(),
        descriptors: Vec::new(),
        skipped: Skipped::default(),
        resumed,
    };
    for (t, (status, d)) in plan.tiles.iter().zip(records) {
        match status {
            ENCODED => {
                out.tiles.push(*t);
                out.descriptors.push(d);
            }
            NO_IMAGERY => out.skipped.no_imagery += 1,
            MISSING_TILES => out.skipped.missing_tiles += 1,
            _ => out.skipped.no_content += 1,
        }
    }
    Ok(out)
}

/// Where `--save-crops` puts a tile's crop (relative to its folder: `tiles/ID.png`).
pub fn crop_file(tile_id: u32) -> String {
    format!("tiles/{tile_id:07}.png")
}

fn crop_path(dir: &Path, tile_id: u32) -> PathBuf {
    dir.join(crop_file(tile_id))
}

fn save_png(path: &Path, img: &RgbImage) -> Result<(), ImageryError> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| ImageryError::io(path, std::io::Error::other(e)))?;
    crate::fsio::write_atomic(path, bytes.get_ref())
        .map_err(|e| ImageryError::io(path, std::io::Error::other(e.to_string())))
}
