//! Hash-based value noise: stateless, so any pixel of any tile can be shaded alone.

use super::rng::mix64;

/// One multiply-xorshift round over the packed lattice point: plenty for texture noise
/// and several times cheaper than the keyed hash used for object placement.
#[inline]
fn lattice(seed: u64, x: i64, y: i64) -> f32 {
    let h = mix64(
        seed ^ (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f),
    );
    (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// `floor` without a libm call (x86-64 without SSE4.1 has no rounding instruction).
#[inline]
pub fn ifloor(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i - 1
    } else {
        i
    }
}

/// Smooth value noise in `[0, 1]` with unit lattice spacing.
#[inline]
pub fn value2(seed: u64, x: f64, y: f64) -> f32 {
    let (ix, iy) = (ifloor(x), ifloor(y));
    let (fx, fy) = (ix as f64, iy as f64);
    let (tx, ty) = ((x - fx) as f32, (y - fy) as f32);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = lattice(seed, ix, iy);
    let b = lattice(seed, ix + 1, iy);
    let c = lattice(seed, ix, iy + 1);
    let d = lattice(seed, ix + 1, iy + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal sum of `octaves` value-noise layers at base `scale` metres, in `[0, 1]`.
pub fn fbm(seed: u64, x: f64, y: f64, scale: f64, octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0f32, 1.0f32, 0.0f32, 1.0 / scale);
    for o in 0..octaves {
        sum += amp * value2(seed.wrapping_add(o as u64), x * f, y * f);
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// White noise in `[0, 1)` per integer cell (texture grain, gravel, leaves).
#[inline]
pub fn cell(seed: u64, x: f64, y: f64) -> f32 {
    lattice(seed, ifloor(x), ifloor(y))
}

/// `x` modulo `m` into `[0, m)`, without libm's `fmod`.
#[inline]
pub fn wrap(x: f64, m: f64) -> f64 {
    x - m * ifloor(x / m) as f64
}

/// Fractional part in `[0, 1)` (also for negative `x`), without a libm call.
#[inline]
pub fn frac(x: f64) -> f64 {
    x - ifloor(x) as f64
}
