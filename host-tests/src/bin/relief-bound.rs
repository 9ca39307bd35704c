//! How much a height model gives rectified oblique frames, on a posed sim split, with the
//! sim world's own geometry as a perfect DSM (a vertical ray per output pixel gives the
//! surface height; a ray from the camera tells whether the camera saw that point).
//!
//! Every query is rectified four ways and scored against the split's gallery as
//! `ceusp eval` scores the f32 model:
//! - over the ground plane (what `ceusp eval --pose` does);
//! - over the surface heights placed at the query's *true* location (an oracle);
//! - the same, with the surface points the camera could not see (hidden behind a taller
//!   one) in the view's mean colour instead of the occluder's;
//! - without the oracle: the ground-plane ranking's top K tiles re-ranked, each by the
//!   query rectified over the heights (hidden points masked) placed at *that* tile and
//!   compared with it: what a localizer with a DSM of its area could do.
//!
//! The pipeline's own version, over a DSM GeoTIFF with a ray march through it for the
//! visibility, is `ceusp eval --dsm` (`ceusp_cli::eval::relief`).
//!
//! `cargo run --release -p host-tests --bin relief-bound -- DATASET SEED [STYLE] [K] [MODEL]`
//! (the dataset rendered by `ceusp sim --seed SEED --style STYLE --oblique …`, default
//! preset and origin; K defaults to 5, MODEL to the bundled f32 model).

use std::path::{Path, PathBuf};

use ceusp_cli::eval::{self, Split};
use ceusp_edge::rectify::GimbalPose;
use ceusp_encoder::preprocess::{self, RectifyOptions};
use ceusp_encoder::{Encoder, InputContract};
use ceusp_sim::appearance::Vintage;
use ceusp_sim::dataset::PoseTable;
use ceusp_sim::render::{Hit, Scene, TileCache};
use ceusp_sim::world::World;
use ceusp_sim::{DatasetSpec, Preset};
use image::{DynamicImage, RgbImage};

type Error = Box<dyn std::error::Error + Send + Sync>;

/// The sim world as a height model with visibility.
struct Relief<'a> {
    scene: Scene<'a>,
    top: f64,
}

impl Relief<'_> {
    /// Surface height at world (x, y), metres.
    fn height(&self, x: f64, y: f64) -> f64 {
        match self.scene.cast([x, y, self.top], [0.0, 0.0, -1.0]) {
            Hit::Top(p) | Hit::Facade { p, .. } => p[2],
        }
    }

    /// Whether the camera at `c` sees the surface point `p` (nothing else in between).
    fn sees(&self, c: [f64; 3], p: [f64; 3]) -> bool {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        match self.scene.cast_within(c, d, 1.0 + 1e-6) {
            Some(Hit::Top(h)) | Some(Hit::Facade { p: h, .. }) => {
                (h[0] - p[0]).hypot(h[1] - p[1]).hypot(h[2] - p[2]) < 0.5
            }
            None => true,
        }
    }

    /// The frame rectified over the heights, its view centred on world (cx, cy): as warped,
    /// and with the hidden points in the mean colour of the seen ones; and the hidden share.
    fn warp(
        &self,
        img: &DynamicImage,
        pose: &GimbalPose,
        camera: &str,
        (cx, cy): (f64, f64),
    ) -> Result<(RgbImage, RgbImage, f64), Error> {
        let height = |de: f64, dn: f64| self.height(cx + de, cy + dn) as f32;
        let (over, view) =
            preprocess::rectified_over(img, pose, camera, RectifyOptions::default(), &height)?;
        let (ce, cn) = view.centre_offset_m();
        let camera_at = [cx - ce, cy - cn, pose.agl_m];
        let n = view.out_px();
        let mut seen = vec![true; (n * n) as usize];
        for j in 0..n {
            for i in 0..n {
                let (e, nn) = view.ground_of_output(i, j)?;
                let (x, y) = (cx + e - ce, cy + nn - cn);
                seen[(j * n + i) as usize] = self.sees(camera_at, [x, y, self.height(x, y)]);
            }
        }
        let mut masked = over.clone();
        let hidden = preprocess::fill_unseen(&mut masked, &seen);
        Ok((over, masked, hidden))
    }
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
    let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    dot / (na * nb).max(1e-30)
}

/// One query's descriptors: flat, oracle, oracle masked, and its re-ranked top K.
struct QueryResult {
    flat: Vec<f32>,
    over: Vec<f32>,
    masked: Vec<f32>,
    reranked: Vec<u32>,
    hidden: f64,
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(data), Some(seed)) = (args.first(), args.get(1)) else {
        return Err("usage: relief-bound DATASET SEED [STYLE] [K] [MODEL]".into());
    };
    let data = PathBuf::from(data);
    let mut spec = DatasetSpec::preset(Preset::Default, seed.parse()?);
    spec.style = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let top_k: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let model = args.get(4).map(PathBuf::from).unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/bundled/ceusp_edge_f32.onnx")
    });
    let split = Split::denseuav(&data)?;
    let poses = PoseTable::read(&data.join("pose.csv"))?;
    let encoder = Encoder::load(&model, InputContract::from_onnx(&model)?)?;
    let world = World::generate(spec.world_config());
    let cache = TileCache::with_style(&world, spec.ortho, &spec.appearance());
    let relief = Relief {
        scene: cache.scene(Vintage::Drone),
        top: world.max_height + 10.0,
    };
    let georef = spec.georef();
    eprintln!("encoding {} gallery tiles", split.gallery.len());
    let gallery = eval::encode_items(&encoder, &split.gallery, None, &|_| {})?;
    let size = encoder.contract().size;
    let encode = |rgb: RgbImage| -> Result<Vec<f32>, Error> {
        let resized = preprocess::rgb_resized(&DynamicImage::ImageRgb8(rgb), size);
        Ok(encoder.encode_rgb8(resized.as_raw())?)
    };
    let one = |q: &eval::Item| -> Result<QueryResult, Error> {
        let pose = poses
            .get(&q.path)
            .ok_or_else(|| format!("{}: no pose row", q.path.display()))?;
        let img = preprocess::load_frame(&q.path)?;
        let (plain, _) =
            preprocess::rectified(&img, &pose.pose, &pose.camera, RectifyOptions::default())?;
        let flat = encode(plain)?;
        let truth = georef.to_world(q.position);
        let (over, masked, hidden) = relief.warp(&img, &pose.pose, &pose.camera, truth)?;
        // The ground-plane ranking's top K, each scored over the heights placed at it.
        let ranked = &eval::rank_exact(std::slice::from_ref(&flat), &gallery)[0];
        let mut top: Vec<(f64, u32)> = Vec::new();
        for &g in ranked.iter().take(top_k) {
            let at = georef.to_world(split.gallery[g as usize].position);
            let (_, masked_at, _) = relief.warp(&img, &pose.pose, &pose.camera, at)?;
            top.push((cosine(&encode(masked_at)?, &gallery[g as usize]), g));
        }
        top.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut reranked: Vec<u32> = top.iter().map(|t| t.1).collect();
        reranked.extend(ranked.iter().skip(top_k));
        Ok(QueryResult {
            flat,
            over: encode(over)?,
            masked: encode(masked)?,
            reranked,
            hidden,
        })
    };
    // Two workers, queries interleaved.
    let workers = 2;
    let chunks: Vec<Result<Vec<(usize, QueryResult)>, Error>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let (one, queries) = (&one, &split.queries);
                s.spawn(move || {
                    let mut out = Vec::new();
                    for k in (w..queries.len()).step_by(workers) {
                        out.push((k, one(&queries[k])?));
                        if k % 100 == 99 {
                            eprintln!("{} / {} queries", k + 1, queries.len());
                        }
                    }
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err("a worker panicked".into())))
            .collect()
    });
    let mut results: Vec<(usize, QueryResult)> = Vec::new();
    for c in chunks {
        results.extend(c?);
    }
    results.sort_by_key(|r| r.0);
    let n = results.len() as f64;
    println!(
        "hidden surface points: {:.1} % of the rectified pixels (at the true location)",
        100.0 * results.iter().map(|r| r.1.hidden).sum::<f64>() / n
    );
    let pick = |f: fn(&QueryResult) -> &Vec<f32>| -> Vec<Vec<f32>> {
        results.iter().map(|r| f(&r.1).clone()).collect()
    };
    let reranked: Vec<Vec<u32>> = results.iter().map(|r| r.1.reranked.clone()).collect();
    let rows = [
        (
            "over the ground plane (ceusp eval --pose)",
            eval::rank_exact(&pick(|r| &r.flat), &gallery),
        ),
        (
            "over the true surface heights, at the true location (oracle)",
            eval::rank_exact(&pick(|r| &r.over), &gallery),
        ),
        (
            "the same, hidden points in the mean colour (oracle)",
            eval::rank_exact(&pick(|r| &r.masked), &gallery),
        ),
        (
            "ground-plane top K re-ranked over the heights at each tile, hidden points masked",
            reranked,
        ),
    ];
    for (name, ranking) in rows {
        let s = eval::score(name, &split, &ranking);
        println!(
            "{name}: {} queries × {} tiles, K = {top_k}: R@1 {:.2}, AP {:.2}, SDM@1 {:.2}",
            s.queries,
            s.gallery,
            100.0 * s.r1(),
            100.0 * s.ap,
            100.0 * s.sdm1()
        );
    }
    Ok(())
}
