//! The writer of the DenseUAV layout: [`generate_dataset`] renders the locations line by
//! line (keeping only the tiles of the current and next flight line resident), writes the
//! images into DenseUAV's folders (the gallery links the training crops), then the GPS
//! files and `pose.csv`; and the image encoders it shares with the flight writer.

use std::collections::BTreeSet;
use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use image::codecs::jpeg::JpegEncoder;
use image::codecs::tiff::TiffEncoder;
use image::{ExtendedColorType, ImageEncoder};
use rayon::prelude::*;

use super::{
    gps_entries, plan_locations, pose_rows, render_location, tile_keys, DatasetSpec, Location,
    LocationImages, Split, POSE_FILE, POSE_HEADER,
};
use crate::dataset::denseuav::{self, DenseView, Height, SatVintage};
use crate::dataset::gps::write_entries;
use crate::render::TileCache;
use crate::world::World;
use crate::SimError;

/// Encodes RGB8 as JPEG.
pub fn write_jpeg(path: &Path, rgb: &[u8], w: u32, h: u32, quality: u8) -> Result<(), SimError> {
    let f = fs::File::create(path).map_err(|e| SimError::io(path, e))?;
    JpegEncoder::new_with_quality(BufWriter::new(f), quality)
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::image(path, e))
}

/// Encodes RGB8 as an uncompressed TIFF (as DenseUAV's satellite crops).
pub fn write_tiff(path: &Path, rgb: &[u8], w: u32, h: u32) -> Result<(), SimError> {
    let f = fs::File::create(path).map_err(|e| SimError::io(path, e))?;
    TiffEncoder::new(BufWriter::new(f))
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| SimError::image(path, e))
}

fn mkdir(p: &Path) -> Result<(), SimError> {
    fs::create_dir_all(p).map_err(|e| SimError::io(p, e))
}

/// A hard link (the gallery repeats the training crops), or a copy where links fail.
fn link_or_copy(src: &Path, dst: &Path) -> Result<(), SimError> {
    if dst.exists() {
        fs::remove_file(dst).map_err(|e| SimError::io(dst, e))?;
    }
    if fs::hard_link(src, dst).is_err() {
        fs::copy(src, dst).map_err(|e| SimError::io(dst, e))?;
    }
    Ok(())
}

/// What a generation run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GenerationReport {
    /// Training locations written.
    pub train: usize,
    /// Test locations written.
    pub test: usize,
    /// Image files written (links included).
    pub images: usize,
    /// Orthophoto tiles rendered.
    pub tiles: usize,
    /// Location spacing along and across flight lines, metres.
    pub spacing_m: f64,
    /// Seconds spent generating the vector scene.
    pub world_s: f64,
    /// Seconds spent rendering tiles.
    pub tiles_s: f64,
    /// Seconds spent rendering and writing views.
    pub views_s: f64,
    /// Wall-clock seconds in all.
    pub total_s: f64,
}

/// Writes one location's images into the DenseUAV folders.
fn write_location(
    spec: &DatasetSpec,
    out: &Path,
    loc: &Location,
    imgs: &LocationImages,
) -> Result<usize, SimError> {
    let (drone_dir, sat_dir) = match loc.split {
        Split::Train => (denseuav::TRAIN_DRONE, denseuav::TRAIN_SATELLITE),
        Split::Test => (denseuav::QUERY_DRONE, denseuav::GALLERY_SATELLITE),
    };
    let (dd, sd) = (
        out.join(drone_dir).join(&loc.id),
        out.join(sat_dir).join(&loc.id),
    );
    mkdir(&dd)?;
    mkdir(&sd)?;
    let mut n = 0;
    for (h, height) in Height::ALL.into_iter().enumerate() {
        let (img, _, params) = &imgs.drone[h];
        write_jpeg(
            &dd.join(DenseView::Drone(height).file_name()),
            img,
            spec.drone_px,
            spec.drone_px,
            params.jpeg_quality,
        )?;
        n += 1;
        for (k, v) in [SatVintage::Current, SatVintage::Old]
            .into_iter()
            .enumerate()
        {
            let name = DenseView::Satellite(height, v).file_name();
            write_tiff(
                &sd.join(&name),
                &imgs.satellite[h][k],
                spec.sat_px,
                spec.sat_px,
            )?;
            n += 1;
            if loc.split == Split::Train {
                let gd = out.join(denseuav::GALLERY_SATELLITE).join(&loc.id);
                mkdir(&gd)?;
                link_or_copy(&sd.join(&name), &gd.join(&name))?;
                n += 1;
            }
        }
    }
    Ok(n)
}

/// Generates a full dataset into `out` in DenseUAV's layout.
///
/// `progress(done, total)` is called after each location (from worker threads).
pub fn generate_dataset(
    spec: &DatasetSpec,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<GenerationReport, SimError> {
    let t0 = Instant::now();
    let locations = plan_locations(spec)?;
    for d in [
        denseuav::TRAIN_DRONE,
        denseuav::TRAIN_SATELLITE,
        denseuav::QUERY_DRONE,
        denseuav::GALLERY_SATELLITE,
    ] {
        mkdir(&out.join(d))?;
    }
    let world = World::generate(spec.world_config());
    let world_s = t0.elapsed().as_secs_f64();
    let mut cache = TileCache::with_style(&world, spec.ortho, &spec.appearance());
    let total = locations.len();
    let done = AtomicUsize::new(0);
    let images = AtomicUsize::new(0);
    let (mut tiles_s, mut views_s) = (0.0, 0.0);
    let first_error: Mutex<Option<SimError>> = Mutex::new(None);
    let mut start = 0;
    while start < locations.len() {
        let line = locations[start].line;
        let end = locations[start..]
            .iter()
            .position(|l| l.line != line)
            .map_or(locations.len(), |p| start + p);
        let batch = &locations[start..end];
        // Tiles of this line and the next: the cache keeps only those.
        let next_end = locations[end..]
            .iter()
            .position(|l| l.line != line + 1)
            .map_or(locations.len(), |p| end + p);
        let mut keys = BTreeSet::new();
        for loc in &locations[start..next_end.min(locations.len())] {
            tile_keys(spec, &cache, loc, &mut keys);
        }
        let t = Instant::now();
        cache.retain_exactly(&keys);
        tiles_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        batch.par_iter().for_each(|loc| {
            let imgs = render_location(spec, &cache, loc);
            match write_location(spec, out, loc, &imgs) {
                Ok(n) => {
                    images.fetch_add(n, Ordering::Relaxed);
                }
                Err(e) => {
                    let mut g = first_error.lock().unwrap_or_else(|p| p.into_inner());
                    g.get_or_insert(e);
                }
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
        });
        views_s += t.elapsed().as_secs_f64();
        if let Some(e) = first_error.lock().unwrap_or_else(|p| p.into_inner()).take() {
            return Err(e);
        }
        start = end;
    }
    let mut all = Vec::new();
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for loc in &locations {
        let e = gps_entries(spec, loc);
        match loc.split {
            Split::Train => train.extend(e.iter().cloned()),
            Split::Test => test.extend(e.iter().cloned()),
        }
        all.extend(e);
    }
    for (name, entries) in [
        (denseuav::GPS_ALL, &all),
        (denseuav::GPS_TRAIN, &train),
        (denseuav::GPS_TEST, &test),
    ] {
        write_entries(&out.join(name), entries)?;
    }
    if spec.oblique_deg.is_some() {
        let mut csv = String::from(POSE_HEADER);
        csv.push('\n');
        for loc in &locations {
            for row in pose_rows(spec, loc) {
                csv.push_str(&row);
                csv.push('\n');
            }
        }
        let path = out.join(POSE_FILE);
        fs::write(&path, csv).map_err(|e| SimError::io(&path, e))?;
    }
    let spacing_m = if locations.len() > 1 {
        (locations[1].y - locations[0].y).abs()
    } else {
        0.0
    };
    Ok(GenerationReport {
        train: spec.train,
        test: spec.test,
        images: images.into_inner(),
        tiles: cache.rendered(),
        spacing_m,
        world_s,
        tiles_s,
        views_s,
        total_s: t0.elapsed().as_secs_f64(),
    })
}

/// The path of a location's image in the layout.
pub fn image_path(out: &Path, loc: &Location, view: DenseView) -> PathBuf {
    let dir = match (loc.split, view) {
        (Split::Train, DenseView::Drone(_)) => denseuav::TRAIN_DRONE,
        (Split::Train, DenseView::Satellite(..)) => denseuav::TRAIN_SATELLITE,
        (Split::Test, DenseView::Drone(_)) => denseuav::QUERY_DRONE,
        (Split::Test, DenseView::Satellite(..)) => denseuav::GALLERY_SATELLITE,
    };
    out.join(dir).join(&loc.id).join(view.file_name())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::spec::small_spec;

    /// FNV-1a over the dataset's files (sorted by path: name, length, bytes).
    fn tree_hash(root: &Path) -> (u64, usize) {
        fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
            for e in fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(root, &p, out);
                } else {
                    let rel = p
                        .strip_prefix(root)
                        .unwrap()
                        .to_string_lossy()
                        .replace('\\', "/");
                    out.push((rel, fs::read(&p).unwrap()));
                }
            }
        }
        let mut files = Vec::new();
        walk(root, root, &mut files);
        files.sort();
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |b: &[u8]| {
            for &x in b {
                h = (h ^ x as u64).wrapping_mul(0x100_0000_01b3);
            }
        };
        for (name, bytes) in &files {
            eat(name.as_bytes());
            eat(&(bytes.len() as u64).to_le_bytes());
            eat(bytes);
        }
        (h, files.len())
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ceusp-layout-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    /// Style 0, nadir: the files are byte-identical to those of the generator before
    /// styles and oblique frames existed (hash recorded from that version).
    #[test]
    fn style0_nadir_output_is_unchanged() {
        let dir = tmp("ref");
        generate_dataset(&small_spec(7), &dir, &|_, _| {}).unwrap();
        let (h, n) = tree_hash(&dir);
        assert!(!dir.join(POSE_FILE).exists());
        let _ = fs::remove_dir_all(&dir);
        eprintln!("reference: {h:#018x} over {n} files");
        assert_eq!((h, n), (REF_HASH, REF_FILES));
    }

    /// The same for a short flight (its frames and trajectory.csv).
    #[test]
    fn style0_flight_output_is_unchanged() {
        use crate::flight::{render_flight, FlightSpec, Waypoint};
        let spec = small_spec(7);
        let flight = FlightSpec {
            waypoints: vec![
                Waypoint {
                    x: 200.0,
                    y: 180.0,
                    alt: 80.0,
                },
                Waypoint {
                    x: 230.0,
                    y: 200.0,
                    alt: 90.0,
                },
            ],
            ..FlightSpec::default_for(&spec)
        };
        let dir = tmp("flight");
        render_flight(&spec, &flight, &dir, &|_, _| {}).unwrap();
        let (h, n) = tree_hash(&dir);
        let _ = fs::remove_dir_all(&dir);
        eprintln!("flight reference: {h:#018x} over {n} files");
        assert_eq!((h, n), (REF_FLIGHT_HASH, REF_FLIGHT_FILES));
    }

    #[test]
    fn oblique_dataset_writes_one_pose_row_per_drone_image() {
        let spec = DatasetSpec {
            oblique_deg: Some((0.0, 50.0)),
            any_heading: true,
            style: 3,
            ..small_spec(9)
        };
        let dir = tmp("oblique");
        let report = generate_dataset(&spec, &dir, &|_, _| {}).unwrap();
        assert_eq!(report.images, 5 * 9 + 3 * 6);
        let text = fs::read_to_string(dir.join(POSE_FILE)).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(POSE_HEADER));
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), (spec.train + spec.test) * 3);
        let gps = fs::read_to_string(dir.join(denseuav::GPS_ALL)).unwrap();
        for row in &rows {
            let f: Vec<&str> = row.split(',').collect();
            assert_eq!(f.len(), 6, "{row}");
            assert!(dir.join(f[0]).is_file(), "{row}");
            assert!(gps.contains(f[0]), "{row}");
            let v: Vec<f64> = f[1..5].iter().map(|x| x.parse().unwrap()).collect();
            assert!((-90.0..=-40.0).contains(&v[0]), "{row}");
            assert!(v[1].abs() <= 3.0 && (0.0..360.0).contains(&v[2]), "{row}");
            assert!((75.0..=105.0).contains(&v[3]), "{row}");
            assert_eq!(f[5], "hfov:77.32");
        }
        assert!(rows.iter().any(|r| r.starts_with("test/query_drone/")));
        let _ = fs::remove_dir_all(&dir);
    }

    const REF_FLIGHT_HASH: u64 = 0x9afb_aca2_05ca_5e9f;
    const REF_FLIGHT_FILES: usize = 5;
    const REF_HASH: u64 = 0x511e_9548_3620_794d;
    const REF_FILES: usize = 66;
}
