//! Non-learned retrieval baselines that calibrate the task's difficulty.
//!
//! If a 16×16 thumbnail or a colour histogram already matched drone views to their
//! satellite tiles, the world would be too easy to train anything meaningful on.
//! Queries are the test drone images, the gallery every satellite image of the
//! train + test locations (DenseUAV's protocol); a gallery item is good when it shows
//! the query's location. Metrics come from [`ceusp_edge::metrics`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;

use super::SimError;
use crate::dataset::DenseUav;
use ceusp_edge::geo::GeoPoint;
use ceusp_edge::metrics::Evaluator;

/// A global image descriptor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaselineDescriptor {
    /// 16×16 grey thumbnail, mean removed, L2-normalised.
    Thumbnail,
    /// 8×8×8 RGB histogram, square-rooted (Hellinger), L2-normalised.
    ColourHistogram,
}

impl BaselineDescriptor {
    /// Both descriptors.
    pub const ALL: [BaselineDescriptor; 2] = [
        BaselineDescriptor::Thumbnail,
        BaselineDescriptor::ColourHistogram,
    ];

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            BaselineDescriptor::Thumbnail => "thumbnail16",
            BaselineDescriptor::ColourHistogram => "rgb-hist512",
        }
    }

    /// The descriptor of an RGB8 image.
    pub fn describe(self, rgb: &[u8], w: usize, h: usize) -> Vec<f32> {
        let mut d = match self {
            BaselineDescriptor::Thumbnail => {
                const S: usize = 16;
                let mut acc = vec![0.0f32; S * S];
                let mut cnt = vec![0u32; S * S];
                for y in 0..h {
                    for x in 0..w {
                        let o = (y * w + x) * 3;
                        let l = 0.299 * rgb[o] as f32
                            + 0.587 * rgb[o + 1] as f32
                            + 0.114 * rgb[o + 2] as f32;
                        let k = (y * S / h) * S + x * S / w;
                        acc[k] += l;
                        cnt[k] += 1;
                    }
                }
                let mut v: Vec<f32> = acc
                    .iter()
                    .zip(&cnt)
                    .map(|(a, &c)| a / c.max(1) as f32)
                    .collect();
                let mean = v.iter().sum::<f32>() / v.len() as f32;
                v.iter_mut().for_each(|x| *x -= mean);
                v
            }
            BaselineDescriptor::ColourHistogram => {
                let mut v = vec![0.0f32; 512];
                for p in rgb.chunks_exact(3) {
                    v[(p[0] as usize >> 5) * 64
                        + (p[1] as usize >> 5) * 8
                        + (p[2] as usize >> 5)] += 1.0;
                }
                v.iter_mut().for_each(|x| *x = x.sqrt());
                v
            }
        };
        let n = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        if n > 0.0 {
            d.iter_mut().for_each(|x| *x /= n);
        }
        d
    }
}

/// The outcome of a baseline evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct BaselineReport {
    /// Descriptor evaluated.
    pub descriptor: BaselineDescriptor,
    /// Query images.
    pub queries: usize,
    /// Gallery images.
    pub gallery: usize,
    /// Recall@1, @5, @10.
    pub recall: [f64; 3],
    /// Mean average precision.
    pub ap: f64,
    /// SDM@1 and SDM@3.
    pub sdm: [f64; 2],
    /// Mean top-1 error, metres.
    pub mean_error_m: f64,
    /// Wall-clock seconds (decoding included).
    pub seconds: f64,
}

struct Item {
    id: String,
    position: GeoPoint,
    path: PathBuf,
}

fn items(ds: &DenseUav, locations: &[crate::dataset::Location]) -> Result<Vec<Item>, SimError> {
    let mut v = Vec::new();
    for loc in locations {
        let position = ds
            .position(&loc.id)
            .ok_or_else(|| SimError::MissingGps(loc.id.clone()))?;
        for p in &loc.images {
            v.push(Item {
                id: loc.id.clone(),
                position,
                path: p.clone(),
            });
        }
    }
    Ok(v)
}

fn load(path: &Path) -> Result<(Vec<u8>, usize, usize), SimError> {
    let img = image::open(path)
        .map_err(|e| SimError::image(path, e))?
        .to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}

/// Evaluates descriptors on a DenseUAV-layout dataset (images are decoded once).
pub fn evaluate(
    root: &Path,
    descriptors: &[BaselineDescriptor],
) -> Result<Vec<BaselineReport>, SimError> {
    let t0 = Instant::now();
    let ds = DenseUav::open(root)?;
    let queries = items(&ds, &ds.query_drone)?;
    let gallery = items(&ds, &ds.gallery_satellite)?;
    if queries.is_empty() || gallery.is_empty() {
        return Err(SimError::InvalidSpec(
            "the dataset has no query or no gallery images".into(),
        ));
    }
    let describe_all = |list: &[Item]| -> Result<Vec<Vec<Vec<f32>>>, SimError> {
        list.par_iter()
            .map(|it| {
                let (rgb, w, h) = load(&it.path)?;
                Ok(descriptors.iter().map(|d| d.describe(&rgb, w, h)).collect())
            })
            .collect()
    };
    let qd = describe_all(&queries)?;
    let gd = describe_all(&gallery)?;
    let decode_s = t0.elapsed().as_secs_f64();
    let mut reports = Vec::new();
    for (k, &desc) in descriptors.iter().enumerate() {
        let t = Instant::now();
        let rankings: Vec<Vec<u32>> = qd
            .par_iter()
            .map(|q| {
                let mut scored: Vec<(f32, u32)> = gd
                    .iter()
                    .enumerate()
                    .map(|(i, g)| {
                        (
                            q[k].iter().zip(&g[k]).map(|(a, b)| a * b).sum::<f32>(),
                            i as u32,
                        )
                    })
                    .collect();
                scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
                scored.into_iter().map(|s| s.1).collect()
            })
            .collect();
        let mut ev: Evaluator<10> = Evaluator::new(gallery.len());
        for (qi, ranking) in rankings.iter().enumerate() {
            let q = &queries[qi];
            ev.add_query(
                ranking,
                |g| gallery[g as usize].id == q.id,
                |_| false,
                q.position,
                |g| gallery[g as usize].position,
            );
        }
        let s = ev.summary();
        reports.push(BaselineReport {
            descriptor: desc,
            queries: queries.len(),
            gallery: gallery.len(),
            recall: [1, 5, 10].map(|k| s.recall_at(k).unwrap_or(0.0)),
            ap: s.ap(),
            sdm: [1, 3].map(|k| s.sdm_at(k).unwrap_or(0.0)),
            mean_error_m: s.mean_top1_error_m(),
            seconds: decode_s / descriptors.len() as f64 + t.elapsed().as_secs_f64(),
        });
    }
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptors_are_unit_length() {
        let img: Vec<u8> = (0..32 * 32 * 3).map(|i| (i * 7 % 251) as u8).collect();
        for d in BaselineDescriptor::ALL {
            let v = d.describe(&img, 32, 32);
            let n: f32 = v.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4, "{}", d.name());
        }
    }
}
