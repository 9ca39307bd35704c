//! The drone's imaging chain: exposure, white balance, vignetting, lens/motion blur,
//! sensor noise and 8-bit quantisation (JPEG compression happens at encoding).

use super::rng::Rng;

/// Per-image sensor settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorParams {
    /// Exposure gain.
    pub gain: f32,
    /// Per-channel white-balance error.
    pub balance: [f32; 3],
    /// Brightness loss at the image corners (0 = none).
    pub vignette: f32,
    /// Gaussian blur sigma, px.
    pub blur_sigma: f32,
    /// Extra blur along a random direction (motion), px of extent.
    pub motion_px: f32,
    /// Motion direction, radians.
    pub motion_dir: f32,
    /// Gaussian noise sigma in 0–255 units.
    pub noise_sigma: f32,
    /// JPEG quality.
    pub jpeg_quality: u8,
}

impl SensorParams {
    /// Settings drawn for one image.
    pub fn draw(rng: &mut Rng) -> Self {
        SensorParams {
            gain: rng.range(0.78, 1.25) as f32,
            balance: [
                rng.range(0.95, 1.05) as f32,
                1.0,
                rng.range(0.94, 1.06) as f32,
            ],
            vignette: rng.range(0.05, 0.3) as f32,
            blur_sigma: rng.range(0.4, 1.3) as f32,
            motion_px: if rng.chance(0.25) {
                rng.range(1.0, 3.0) as f32
            } else {
                0.0
            },
            motion_dir: rng.range(0.0, std::f64::consts::PI) as f32,
            noise_sigma: rng.range(1.0, 5.0) as f32,
            jpeg_quality: rng.range(72.0, 93.0) as u8,
        }
    }

    /// No degradation at all (tests, references).
    pub fn clean() -> Self {
        SensorParams {
            gain: 1.0,
            balance: [1.0; 3],
            vignette: 0.0,
            blur_sigma: 0.0,
            motion_px: 0.0,
            motion_dir: 0.0,
            noise_sigma: 0.0,
            jpeg_quality: 95,
        }
    }
}

fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    if sigma < 0.05 {
        return vec![1.0];
    }
    let r = (3.0 * sigma).ceil() as i32;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

fn convolve(img: &[[f32; 3]], w: usize, h: usize, k: &[f32], horizontal: bool) -> Vec<[f32; 3]> {
    let r = (k.len() / 2) as i64;
    let mut out = vec![[0.0f32; 3]; img.len()];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for (t, kv) in k.iter().enumerate() {
                let o = t as i64 - r;
                let (sx, sy) = if horizontal {
                    ((x as i64 + o).clamp(0, w as i64 - 1) as usize, y)
                } else {
                    (x, (y as i64 + o).clamp(0, h as i64 - 1) as usize)
                };
                let p = img[sy * w + sx];
                acc[0] += p[0] * kv;
                acc[1] += p[1] * kv;
                acc[2] += p[2] * kv;
            }
            out[y * w + x] = acc;
        }
    }
    out
}

/// Applies the imaging chain to a rendered view (0–255 floats) and quantises to RGB8.
pub fn develop(img: Vec<[f32; 3]>, w: usize, h: usize, p: &SensorParams, rng: &mut Rng) -> Vec<u8> {
    let k = gaussian_kernel(p.blur_sigma);
    let mut img = if k.len() > 1 {
        let t = convolve(&img, w, h, &k, true);
        convolve(&t, w, h, &k, false)
    } else {
        img
    };
    if p.motion_px > 0.5 {
        // A short line kernel, applied along the dominant axis of the motion direction.
        let n = p.motion_px.round() as usize * 2 + 1;
        let line = vec![1.0 / n as f32; n];
        img = convolve(
            &img,
            w,
            h,
            &line,
            p.motion_dir.cos().abs() >= p.motion_dir.sin().abs(),
        );
    }
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let norm = 1.0 / (cx * cx + cy * cy);
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
            let v = 1.0 - p.vignette * (dx * dx + dy * dy) * norm;
            let px = img[y * w + x];
            for (c, &value) in px.iter().enumerate() {
                let noise = if p.noise_sigma > 0.0 {
                    rng.normal() as f32 * p.noise_sigma
                } else {
                    0.0
                };
                let val = value * p.gain * p.balance[c] * v + noise;
                out.push(val.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clean_develop_is_identity_and_blur_preserves_mean() {
        let img: Vec<[f32; 3]> = (0..64)
            .map(|i| [i as f32, 100.0, 255.0 - i as f32])
            .collect();
        let out = develop(img.clone(), 8, 8, &SensorParams::clean(), &mut Rng::new(1));
        assert_eq!(out[3], 1);
        assert_eq!(out[4], 100);
        let k = gaussian_kernel(1.0);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
}
