//! The upper bound of a height-aware rectification on a posed sim split: every oblique
//! query rectified over the sim world's own surface heights (a perfect DSM, by a vertical
//! ray per output pixel) placed at the query's *true* location (an oracle: a localizer
//! does not know it; a real one would place it at each candidate tile and re-rank), then
//! scored against the split's gallery as `ceusp eval` scores the f32 model. The same
//! queries rectified over the ground plane (what `ceusp eval --pose` does) are scored
//! beside it, and a third time with the surface points the camera could not see (hidden
//! behind a taller one: a ray from the camera meets something else first) filled with the
//! view's mean colour instead of the occluder's.
//!
//! `cargo run --release -p host-tests --bin relief-bound -- DATASET SEED [STYLE] [MODEL]`
//! (the dataset rendered by `ceusp sim --seed SEED --style STYLE --oblique …`, default
//! preset and origin; MODEL defaults to the bundled f32 model).

use std::path::{Path, PathBuf};

use ceusp_cli::eval::{self, Split};
use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_encoder::{Encoder, InputContract};
use ceusp_sim::appearance::Vintage;
use ceusp_sim::dataset::PoseTable;
use ceusp_sim::render::{Hit, TileCache};
use ceusp_sim::world::World;
use ceusp_sim::{DatasetSpec, Preset};
use image::DynamicImage;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(data), Some(seed)) = (args.first(), args.get(1)) else {
        return Err("usage: relief-bound DATASET SEED [STYLE] [MODEL]".into());
    };
    let data = PathBuf::from(data);
    let mut spec = DatasetSpec::preset(Preset::Default, seed.parse()?);
    spec.style = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let model = args.get(3).map(PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/bundled/ceusp_edge_f32.onnx")
    });
    let split = Split::denseuav(&data)?;
    let poses = PoseTable::read(&data.join("pose.csv"))?;
    let encoder = Encoder::load(&model, InputContract::from_onnx(&model)?)?;
    let world = World::generate(spec.world_config());
    let cache = TileCache::with_style(&world, spec.ortho, &spec.appearance());
    let scene = cache.scene(Vintage::Drone);
    let georef = spec.georef();
    let top = world.max_height + 10.0;
    let surface = |x: f64, y: f64| -> f32 {
        match scene.cast([x, y, top], [0.0, 0.0, -1.0]) {
            Hit::Top(p) | Hit::Facade { p, .. } => p[2] as f32,
        }
    };
    eprintln!("encoding {} gallery tiles", split.gallery.len());
    let gallery = eval::encode_items(&encoder, &split.gallery, None, &|_| {})?;
    let size = encoder.contract().size;
    let (mut flat, mut relief, mut visible) = (Vec::new(), Vec::new(), Vec::new());
    let mut hidden_share = 0.0;
    for (k, q) in split.queries.iter().enumerate() {
        let pose = poses
            .get(&q.path)
            .ok_or_else(|| format!("{}: no pose row", q.path.display()))?;
        let img = preprocess::load_frame(&q.path)?;
        let (cx, cy) = georef.to_world(q.position);
        let encode = |rgb: image::RgbImage| {
            let resized = preprocess::rgb_resized(&DynamicImage::ImageRgb8(rgb), size);
            encoder.encode_rgb8(resized.as_raw())
        };
        let options = RectifyOptions::default();
        let (plain, _) = preprocess::rectified(&img, &pose.pose, &pose.camera, options)?;
        flat.push(encode(plain)?);
        let height = |de: f64, dn: f64| surface(cx + de, cy + dn);
        let (over, view) =
            preprocess::rectified_over(&img, &pose.pose, &pose.camera, options, &height)?;
        // The camera, in world metres: the nadir point is the centre less its offset.
        let (ce, cn) = view.centre_offset_m();
        let camera = [cx - ce, cy - cn, pose.pose.agl_m];
        let n = view.out_px();
        let mut masked = over.clone();
        let mut hidden = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let (e, nn) = view.ground_of_output(i, j)?;
                let (x, y) = (cx + e - ce, cy + nn - cn);
                let p = [x, y, surface(x, y) as f64];
                let d = [p[0] - camera[0], p[1] - camera[1], p[2] - camera[2]];
                let seen = match scene.cast_within(camera, d, 1.0 + 1e-6) {
                    Some(Hit::Top(h)) | Some(Hit::Facade { p: h, .. }) => {
                        (h[0] - p[0]).hypot(h[1] - p[1]).hypot(h[2] - p[2]) < 0.5
                    }
                    None => true,
                };
                if !seen {
                    hidden.push((j, i)); // row-major order, for the binary search
                }
            }
        }
        let shown = (n * n) as usize - hidden.len();
        let mut mean = [0f64; 3];
        for (k, px) in over.pixels().enumerate() {
            let (i, j) = (k as u32 % n, k as u32 / n);
            if hidden.binary_search(&(j, i)).is_err() {
                for c in 0..3 {
                    mean[c] += px[c] as f64 / shown.max(1) as f64;
                }
            }
        }
        let fill = image::Rgb(mean.map(|v| v.round() as u8));
        for &(j, i) in &hidden {
            masked.put_pixel(i, j, fill);
        }
        hidden_share += hidden.len() as f64 / (n * n) as f64 / split.queries.len() as f64;
        relief.push(encode(over)?);
        visible.push(encode(masked)?);
        if k % 100 == 99 {
            eprintln!("{} / {} queries", k + 1, split.queries.len());
        }
    }
    println!(
        "hidden surface points: {:.1} % of the rectified pixels",
        100.0 * hidden_share
    );
    for (name, queries) in [
        ("ground plane (ceusp eval --pose)", &flat),
        ("over the true surface heights (oracle)", &relief),
        ("the same, hidden points in the mean colour", &visible),
    ] {
        let s = eval::score(name, &split, &eval::rank_exact(queries, &gallery));
        println!(
            "{name}: {} queries × {} tiles: R@1 {:.2}, AP {:.2}, SDM@1 {:.2}",
            s.queries,
            s.gallery,
            100.0 * s.r1(),
            100.0 * s.ap,
            100.0 * s.sdm1()
        );
    }
    Ok(())
}
