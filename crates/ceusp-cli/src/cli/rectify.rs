//! `ceusp rectify`: a copy of a posed dataset with every posed frame warped to the
//! north-up nadir view the encoder sees, so training and fine-tuning use the exact warp
//! of `ceusp eval --pose` and `ceusp locate --pose`; with `--dsm`, over the surface
//! model placed at each frame's labelled location (training frames for the re-rank's
//! view, the hidden ground masked as `--dsm` masks it at run time).

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use ceusp_cli::imagery::Dsm;
use ceusp_edge::geo::GeoPoint;

use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_encoder::EncoderError;
use clap::Args;
use image::codecs::jpeg::JpegEncoder;
use image::ImageFormat;
use rayon::prelude::*;

use super::common::PoseArgs;
use super::progress::bar;

/// `ceusp rectify --dataset ROOT --out OUT`.
#[derive(Debug, Args)]
pub struct RectifyArgs {
    /// Dataset root (DenseUAV layout, or any folder of frames) holding the posed frames.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Where the copy goes (must not exist yet, or be empty). Frames in the pose file are
    /// written rectified under the same names; every other file is hard-linked (copied
    /// where links are not possible), the pose file itself is left out.
    #[arg(long)]
    pub out: PathBuf,
    /// The poses (default: `ROOT/pose.csv`) and the footprint.
    #[command(flatten)]
    pub pose: PoseArgs,
    /// JPEG quality of rectified `.jpg`/`.jpeg` frames (TIFF and PNG stay lossless; any other
    /// extension gets PNG bytes).
    #[arg(long, default_value_t = 95, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub quality: u8,
    /// Leave out frames whose pose cannot be rectified (horizon in or near the view, a
    /// footprint beyond the ground) instead of stopping at the first; they are listed.
    #[arg(long)]
    pub skip_bad_poses: bool,
    /// Rectify over this surface model (single-band height GeoTIFF) placed at each frame's
    /// location from the dataset's GPS file (DenseUAV layout), hidden ground masked.
    #[arg(long)]
    pub dsm: Option<PathBuf>,
}

/// A surface model and where each drone frame's centre lies.
type Placed<'a> = (&'a Dsm, &'a HashMap<PathBuf, GeoPoint>);

/// What became of one file of the dataset.
enum Outcome {
    Linked,
    Rectified,
    /// A frame left out (`--skip-bad-poses`), and why.
    Skipped(String),
}

/// Runs `ceusp rectify`.
pub fn run(mut args: RectifyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let root = args
        .dataset
        .canonicalize()
        .map_err(|e| format!("{}: {e}", args.dataset.display()))?;
    // Canonical, so the table's frame paths are the ones the walk below yields.
    let pose_file = args
        .pose
        .pose
        .clone()
        .unwrap_or_else(|| root.join("pose.csv"));
    let pose_file = pose_file
        .canonicalize()
        .map_err(|e| format!("{}: {e}", pose_file.display()))?;
    args.pose.pose = Some(pose_file.clone());
    let (poses, options) = args.pose.load()?;
    let poses = poses.ok_or("no pose table")?;
    let files = walk(&root)?;
    let out_abs = std::path::absolute(&args.out)?;
    if out_abs.starts_with(&root) {
        return Err(format!("--out {} lies inside the dataset", args.out.display()).into());
    }

    let dsm = args.dsm.as_deref().map(Dsm::open).transpose()?;
    let mut places = HashMap::new();
    if dsm.is_some() {
        let ds = ceusp_sim::dataset::DenseUav::open(&root)?;
        for loc in ds.train_drone.iter().chain(&ds.query_drone) {
            let p = ds
                .position(&loc.id)
                .ok_or_else(|| format!("location {} has no GPS row", loc.id))?;
            for img in &loc.images {
                places.insert(img.clone(), p);
            }
        }
    }
    let placed = dsm.as_ref().map(|d| (d, &places));
    let progress = bar(files.len(), "files");
    let skip = args.skip_bad_poses;
    // Into a staging directory, renamed to `--out` when complete (a non-empty `--out` is
    // refused first): an interrupted run leaves nothing half-written.
    let (rectified, linked, skipped) = ceusp_cli::fsio::replace_dir(&out_abs, None, |dir| {
        let outcomes: Vec<Option<Outcome>> = files
            .par_iter()
            .map(|src| {
                let r = copy_one(
                    src,
                    &root,
                    dir,
                    &pose_file,
                    &poses,
                    options,
                    args.quality,
                    skip,
                    placed,
                );
                progress.inc(1);
                r
            })
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        progress.finish_and_clear();
        let (mut rectified, mut linked) = (0, 0);
        let mut skipped = Vec::new();
        for (file, o) in files.iter().zip(outcomes) {
            match o {
                Some(Outcome::Rectified) => rectified += 1,
                Some(Outcome::Linked) => linked += 1,
                Some(Outcome::Skipped(why)) => skipped.push((file, why)),
                None => {}
            }
        }
        // Checked before the copy is published: a pose file naming frames that are not
        // there leaves no output.
        if rectified + skipped.len() != poses.len() {
            return Err(format!(
                "{} of the {} frames in {} were found under {}",
                rectified + skipped.len(),
                poses.len(),
                pose_file.display(),
                root.display()
            ));
        }
        Ok((rectified, linked, skipped))
    })?;
    for (file, why) in &skipped {
        eprintln!("left out {}: {why}", file.display());
    }
    println!(
        "{rectified} frames rectified, {} left out (bad pose), {linked} other files linked → {}",
        skipped.len(),
        args.out.display()
    );
    Ok(())
}

/// Writes one file of the copy (`None`: the pose file, not copied).
#[allow(clippy::too_many_arguments)]
fn copy_one(
    src: &Path,
    root: &Path,
    out: &Path,
    pose_file: &Path,
    poses: &ceusp_sim::dataset::PoseTable,
    options: RectifyOptions,
    quality: u8,
    skip_bad_poses: bool,
    placed: Option<Placed<'_>>,
) -> Result<Option<Outcome>, Box<dyn std::error::Error + Send + Sync>> {
    if src == pose_file {
        return Ok(None);
    }
    let rel = src.strip_prefix(root)?;
    let dst = out.join(rel);
    if let Some(parent) = dst.parent() {
        fs::create_dir_all(parent)?;
    }
    let Some(pose) = poses.get(src) else {
        if fs::hard_link(src, &dst).is_err() {
            fs::copy(src, &dst)?;
        }
        return Ok(Some(Outcome::Linked));
    };
    let img = preprocess::load(src)?;
    let warped = match placed {
        None => preprocess::rectified(&img, &pose.pose, &pose.camera, options).map(|v| v.0),
        Some((dsm, places)) => {
            let place = places.get(src).ok_or_else(|| {
                format!(
                    "{}: a posed frame with no location in the dataset",
                    src.display()
                )
            })?;
            ceusp_cli::eval::relief::rectified_at(
                dsm,
                &img,
                (&pose.pose, pose.camera.as_str(), options),
                *place,
            )
            .map(|v| v.rgb)
        }
    };
    let view = match warped {
        Ok(view) => view,
        Err(EncoderError::Rectify { error, .. }) if skip_bad_poses => {
            return Ok(Some(Outcome::Skipped(error.to_string())));
        }
        Err(EncoderError::Rectify { error, .. }) => {
            return Err(EncoderError::Rectify {
                path: Some(src.to_path_buf()),
                error,
            }
            .into())
        }
        Err(e) => return Err(e.into()),
    };
    // Into `replace_dir`'s staging directory, which is synced and renamed in whole once
    // complete: a temp file and an fsync per frame would repeat that work.
    let format = ImageFormat::from_path(&dst).unwrap_or(ImageFormat::Png);
    let mut w = std::io::BufWriter::new(fs::File::create(&dst)?);
    match format {
        ImageFormat::Jpeg => {
            view.write_with_encoder(JpegEncoder::new_with_quality(&mut w, quality))
        }
        ImageFormat::Tiff | ImageFormat::Png => view.write_to(&mut w, format),
        _ => view.write_to(&mut w, ImageFormat::Png),
    }?;
    std::io::Write::flush(&mut w)?;
    Ok(Some(Outcome::Rectified))
}

/// Every regular file under `root`, sorted.
fn walk(root: &Path) -> Result<Vec<PathBuf>, std::io::Error> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in fs::read_dir(&dir)? {
            let entry = entry?;
            let kind = entry.file_type()?;
            if kind.is_dir() {
                stack.push(entry.path());
            } else if kind.is_file() {
                out.push(entry.path());
            }
        }
    }
    out.sort();
    Ok(out)
}
