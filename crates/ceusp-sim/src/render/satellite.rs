//! Satellite crops: north-up squares of the orthophoto resampled with an exact area
//! filter, and the world rectangle a crop reads (so its tiles can be made resident).

use super::{Mosaic, OrthoSpec, Rect};

/// Area-resampling weights: for each output index, `(first source index, weights)`.
fn area_weights(src0: f64, scale: f64, out: u32) -> Vec<(i64, Vec<f32>)> {
    (0..out)
        .map(|i| {
            let (a, b) = (src0 + i as f64 * scale, src0 + (i + 1) as f64 * scale);
            let first = a.floor() as i64;
            let mut w = Vec::new();
            let mut k = first;
            while (k as f64) < b {
                let overlap = (b.min((k + 1) as f64) - a.max(k as f64)).max(0.0);
                w.push((overlap / scale) as f32);
                k += 1;
            }
            (first, w)
        })
        .collect()
}

/// A north-up satellite crop: `crop_px` orthophoto pixels square around `(cx, cy)`,
/// resampled to `out_px` with an exact area (box) filter, separably.
pub fn satellite_view(m: &Mosaic<'_>, cx: f64, cy: f64, crop_px: u32, out_px: u32) -> Vec<u8> {
    let g = m.spec.gsd_m;
    let (cgx, cgy) = (cx / g, (m.size_m - cy) / g);
    let scale = crop_px as f64 / out_px as f64;
    let (sx0, sy0) = (cgx - crop_px as f64 / 2.0, cgy - crop_px as f64 / 2.0);
    let wx = area_weights(sx0, scale, out_px);
    let wy = area_weights(sy0, scale, out_px);
    let ix0 = wx[0].0;
    let ix1 = wx.last().map_or(ix0, |(f, w)| f + w.len() as i64);
    let width = (ix1 - ix0) as usize;
    // Horizontal pass over the source rows the vertical pass needs.
    let iy0 = wy[0].0;
    let iy1 = wy.last().map_or(iy0, |(f, w)| f + w.len() as i64);
    let mut rows = vec![[0.0f32; 3]; (iy1 - iy0) as usize * out_px as usize];
    let mut line = vec![[0.0f32; 3]; width];
    for (r, iy) in (iy0..iy1).enumerate() {
        m.row_into(iy, ix0, &mut line);
        for (i, (first, w)) in wx.iter().enumerate() {
            let mut acc = [0.0f32; 3];
            for (t, wt) in w.iter().enumerate() {
                let p = line[(first - ix0) as usize + t];
                acc[0] += p[0] * wt;
                acc[1] += p[1] * wt;
                acc[2] += p[2] * wt;
            }
            rows[r * out_px as usize + i] = acc;
        }
    }
    let mut out = vec![0u8; (out_px * out_px * 3) as usize];
    for (j, (first, w)) in wy.iter().enumerate() {
        for i in 0..out_px as usize {
            let mut acc = [0.0f32; 3];
            for (t, wt) in w.iter().enumerate() {
                let p = rows[((first - iy0) as usize + t) * out_px as usize + i];
                acc[0] += p[0] * wt;
                acc[1] += p[1] * wt;
                acc[2] += p[2] * wt;
            }
            let o = (j * out_px as usize + i) * 3;
            for c in 0..3 {
                out[o + c] = (acc[c] + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// The world rectangle a satellite crop reads (with a filter margin).
pub fn satellite_rect(spec: &OrthoSpec, cx: f64, cy: f64, crop_px: u32) -> Rect {
    let h = crop_px as f64 * spec.gsd_m / 2.0 + 2.0 * spec.gsd_m;
    (cx - h, cy - h, cx + h, cy + h)
}
