//! Rectification on the simulator's renders: an oblique frame (45° off nadir, any
//! heading), warped by `ceusp_edge::rectify` from its `pose.csv` row, must look like the
//! nadir north-up frame of the same ground (normalised cross-correlation of the grey
//! images), and much more so than the frame as shot. Buildings lean in the oblique view
//! (flat-ground rectification cannot undo parallax), so the bound is well below 1; on
//! the same world draped flat (`Relief::Flat`) the rectified frame must come much closer,
//! and so must the frame rectified over the world's surface model (a `ceusp sim --dsm`
//! GeoTIFF) on the ground the camera saw.

use std::path::{Path, PathBuf};

use ceusp_cli::eval::Split;
use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_sim::dataset::PoseTable;
use ceusp_sim::render::Relief;
use ceusp_sim::{generate_dataset, DatasetSpec, Preset};

/// The same locations rendered twice: nadir north-up (no tilt, no yaw) and oblique.
fn twin(name: &str, oblique: bool, relief: Relief) -> PathBuf {
    twin_at(name, oblique, relief, 256)
}

/// [`twin`] with frames of `drone_px` pixels across.
fn twin_at(name: &str, oblique: bool, relief: Relief, drone_px: u32) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let mut spec = DatasetSpec::preset(Preset::Default, 23);
    spec.relief = relief;
    spec.train = 2;
    spec.test = 12;
    spec.drone_px = drone_px;
    spec.track_heading = false;
    if oblique {
        spec.oblique_deg = Some((45.0, 45.0));
        spec.any_heading = true;
    } else {
        spec.max_tilt_deg = 0.0;
        spec.max_yaw_deg = 0.0;
    }
    if !dir.join("Dense_GPS_ALL.txt").is_file() {
        let _ = std::fs::remove_dir_all(&dir);
        generate_dataset(&spec, &dir, &|_, _| {}).expect("sim renders");
    }
    dir
}

/// Normalised cross-correlation of the grey levels over pixels both images cover
/// (rectified pixels outside the frame are black).
fn ncc(a: &[u8], b: &[u8]) -> f64 {
    let grey = |p: &[u8]| (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0;
    let pairs: Vec<(f64, f64)> = a
        .chunks(3)
        .zip(b.chunks(3))
        .filter(|(p, q)| p.iter().any(|&v| v > 0) && q.iter().any(|&v| v > 0))
        .map(|(p, q)| (grey(p), grey(q)))
        .collect();
    let n = pairs.len() as f64;
    let (ma, mb) = pairs
        .iter()
        .fold((0.0, 0.0), |(x, y), (p, q)| (x + p / n, y + q / n));
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (p, q) in &pairs {
        sab += (p - ma) * (q - mb);
        saa += (p - ma) * (p - ma);
        sbb += (q - mb) * (q - mb);
    }
    sab / (saa * sbb).sqrt()
}

fn pixels(path: &Path) -> Vec<u8> {
    preprocess::load(path).unwrap().to_rgb8().into_raw()
}

/// Mean NCC of rectified oblique frames with the nadir frames of the same ground, of the
/// frames as shot, and of rectified frames with the nadir frames of other places.
fn correlations(relief: Relief) -> (f64, f64, f64) {
    let tag = match relief {
        Relief::Scene => "",
        Relief::Flat => "-flat",
    };
    let nadir = Split::denseuav(&twin(&format!("rectify-nadir{tag}"), false, relief)).unwrap();
    let oblique_dir = twin(&format!("rectify-oblique{tag}"), true, relief);
    let oblique = Split::denseuav(&oblique_dir).unwrap();
    let poses = PoseTable::read(&oblique_dir.join("pose.csv")).unwrap();
    assert_eq!(nadir.queries.len(), oblique.queries.len());
    let (mut rectified, mut as_shot, mut other) = (Vec::new(), Vec::new(), Vec::new());
    for (i, (n, o)) in nadir.queries.iter().zip(&oblique.queries).enumerate() {
        assert_eq!(
            (n.location.as_str(), n.height_m),
            (o.location.as_str(), o.height_m)
        );
        let pose = poses
            .get(&o.path)
            .expect("every oblique frame has a pose row");
        let img = preprocess::load(&o.path).unwrap();
        // The nadir frame's footprint (the default) at the nadir frame's size.
        let (warped, view) =
            preprocess::rectified(&img, &pose.pose, &pose.camera, RectifyOptions::default())
                .unwrap();
        let (east, north) = view.centre_offset_m();
        let offset = (east * east + north * north).sqrt();
        assert!(
            (offset - pose.pose.agl_m).abs() < 1e-6 * pose.pose.agl_m,
            "45°: offset = height"
        );
        let reference = pixels(&n.path);
        rectified.push(ncc(warped.as_raw(), &reference));
        as_shot.push(ncc(&pixels(&o.path), &reference));
        let elsewhere = &nadir.queries[(i + 7) % nadir.queries.len()];
        other.push(ncc(warped.as_raw(), &pixels(&elsewhere.path)));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (r, s, o) = (mean(&rectified), mean(&as_shot), mean(&other));
    println!(
        "{relief:?}: {} frames: NCC with the nadir frame of the same ground: rectified {r:.3} \
         (min {:.3}), as shot {s:.3}; rectified vs another place {o:.3}",
        rectified.len(),
        rectified.iter().copied().fold(1.0, f64::min)
    );
    (r, s, o)
}

#[test]
fn rectified_oblique_frames_match_the_nadir_frames_of_the_same_ground() {
    let (r, s, o) = correlations(Relief::Scene);
    // Measured: rectified 0.563 (min 0.210), as shot 0.020, another place 0.072 (36 frames).
    assert!(
        r > 0.45,
        "rectified frames should resemble the nadir view: {r:.3}"
    );
    assert!(
        r > s + 0.25,
        "rectification should help: {r:.3} vs {s:.3} as shot"
    );
    assert!(
        r > o + 0.3,
        "and match its own ground, not any: {r:.3} vs {o:.3}"
    );
}

#[test]
fn on_flat_ground_rectification_leaves_only_resolution_and_haze() {
    let (flat, _, other) = correlations(Relief::Flat);
    let (relief, _, _) = correlations(Relief::Scene);
    assert!(
        flat > 0.8 && flat > relief + 0.15,
        "without relief the rectified frame should nearly be the nadir one: {flat:.3} (relief {relief:.3})"
    );
    assert!(flat > other + 0.5, "{flat:.3} vs another place {other:.3}");
}

/// NCC over the pixels `keep` selects.
fn ncc_where(a: &[u8], b: &[u8], keep: &[bool]) -> f64 {
    let pick = |img: &[u8]| -> Vec<u8> {
        img.chunks(3)
            .zip(keep)
            .filter(|(_, &k)| k)
            .flat_map(|(p, _)| p.iter().copied())
            .collect()
    };
    ncc(&pick(a), &pick(b))
}

#[test]
fn over_the_surface_model_the_seen_ground_matches_the_satellite_tile() {
    let oblique_dir = twin("rectify-oblique", true, Relief::Scene);
    let oblique = Split::denseuav(&oblique_dir).unwrap();
    let poses = PoseTable::read(&oblique_dir.join("pose.csv")).unwrap();
    // The twin's world, as `ceusp sim --dsm 0.5` writes it.
    let spec = DatasetSpec::preset(Preset::Default, 23);
    let dsm_path = oblique_dir.join("dsm-test.tif");
    ceusp_cli::imagery::write_sim_dsm(&spec, 0.5, &dsm_path).unwrap();
    let dsm = ceusp_cli::imagery::Dsm::open(&dsm_path).unwrap();
    let (mut flat, mut over, mut hidden) = (Vec::new(), Vec::new(), Vec::new());
    for o in &oblique.queries {
        let pose = poses.get(&o.path).unwrap();
        let img = preprocess::load(&o.path).unwrap();
        let (plain, _) =
            preprocess::rectified(&img, &pose.pose, &pose.camera, RectifyOptions::default())
                .unwrap();
        // The frame's centre placed at its true location (the tile a re-rank tries).
        let at = dsm.around(o.position).expect("inside the model");
        let surface = |e: f64, n: f64| at.height(e, n);
        let v = preprocess::rectified_over_surface(
            &img,
            &pose.pose,
            &pose.camera,
            RectifyOptions::default(),
            &surface,
            at.spacing_m(),
        )
        .unwrap();
        // The orthophoto tile of the same ground (same location and height).
        let tile = oblique
            .gallery
            .iter()
            .find(|g| g.location == o.location && g.height_m == o.height_m)
            .expect("a tile of the query's ground");
        let reference =
            preprocess::rgb_resized(&preprocess::load(&tile.path).unwrap(), plain.width());
        flat.push(ncc_where(plain.as_raw(), reference.as_raw(), &v.seen));
        over.push(ncc_where(v.rgb.as_raw(), reference.as_raw(), &v.seen));
        hidden.push(v.hidden);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (f, o, h) = (mean(&flat), mean(&over), mean(&hidden));
    println!(
        "{} frames, on the ground the camera saw: NCC with the satellite tile {o:.3} over \
         the surface model, {f:.3} over the ground plane; {:.1} % hidden",
        flat.len(),
        100.0 * h
    );
    assert!(
        o > f + 0.1,
        "the surface model should undo the relief: {o:.3} vs {f:.3}"
    );
    assert!(h > 0.02 && h < 0.4, "hidden share {h:.3}");
}

/// On flat ground what is left between a rectified 45° frame and the nadir one is the
/// far side's resolution: seen on a model grid of `cells` px, a camera with twice the
/// pixels (frame px per cell at the coarsest point from below 1 to about 1, as
/// `GroundView::frame_px_per_cell` predicts) gives a rectified view closer to the nadir
/// view of the same ground.
#[test]
fn twice_the_pixels_resolve_the_far_side_of_a_rectified_frame() {
    let cells = 112;
    let at = |px: u32| -> (f64, f64, f64) {
        let nadir = Split::denseuav(&twin_at(
            &format!("rectify-nadir-flat-{px}"),
            false,
            Relief::Flat,
            px,
        ))
        .unwrap();
        let dir = twin_at(
            &format!("rectify-oblique-flat-{px}"),
            true,
            Relief::Flat,
            px,
        );
        let oblique = Split::denseuav(&dir).unwrap();
        let poses = PoseTable::read(&dir.join("pose.csv")).unwrap();
        let (mut ncc_sum, mut ncc_twice_sum, mut density) = (0.0, 0.0, Vec::new());
        for (n, o) in nadir.queries.iter().zip(&oblique.queries) {
            let pose = poses.get(&o.path).unwrap();
            let img = preprocess::load(&o.path).unwrap();
            let (warped, view) =
                preprocess::rectified(&img, &pose.pose, &pose.camera, RectifyOptions::default())
                    .unwrap();
            density.push(view.frame_px_per_cell(cells).unwrap());
            // The same view warped on twice the model's grid, as the surface re-rank
            // warps each candidate (`--rerank-px`'s default), not at the frame's size.
            let twice = RectifyOptions {
                out_px: Some(2 * cells),
                ..RectifyOptions::default()
            };
            let (warped_twice, _) =
                preprocess::rectified(&img, &pose.pose, &pose.camera, twice).unwrap();
            let grid = |i: image::RgbImage| {
                preprocess::rgb_resized(&image::DynamicImage::ImageRgb8(i), cells).into_raw()
            };
            let reference = grid(preprocess::load(&n.path).unwrap().to_rgb8());
            ncc_sum += ncc(&grid(warped), &reference);
            ncc_twice_sum += ncc(&grid(warped_twice), &reference);
        }
        density.sort_by(f64::total_cmp);
        let mean = ncc_sum / nadir.queries.len() as f64;
        let mean_twice = ncc_twice_sum / nadir.queries.len() as f64;
        let median = density[density.len() / 2];
        println!(
            "{px} px frames on a {cells}² grid: NCC {mean:.4} ({mean_twice:.4} warped at \
             {} px), frame px per cell (median) {median:.3}",
            2 * cells
        );
        (mean, median, mean_twice)
    };
    let (coarse, coarse_density, _) = at(256);
    let (fine, fine_density, fine_twice) = at(512);
    assert!(
        coarse_density < 0.6 && fine_density > 0.9,
        "{coarse_density:.3} / {fine_density:.3}"
    );
    // Measured: NCC 0.920 at 256 px (0.48 frame px per cell), 0.941 at 512 (0.96).
    assert!(fine > coarse + 0.01, "{fine:.4} vs {coarse:.4}");
    // Warping a frame of 4.6× the grid on 2× the grid keeps what the pixels resolved
    // (measured: NCC 0.9402 against 0.9406 warped at the frame's 512 px).
    assert!(fine_twice > fine - 0.005, "{fine_twice:.4} vs {fine:.4}");
}
