//! Deterministic synthetic descriptors, for tests that need many realistic-looking
//! vectors without an encoder.

use ceusp_edge::geo::LocalPoint;

/// SplitMix64: tiny, seedable, and the same on every platform.
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
    }

    /// `d` standard normal components.
    pub fn normal_vec(&mut self, d: usize) -> Vec<f32> {
        (0..d).map(|_| self.normal()).collect()
    }
}

/// `v / ‖v‖`.
pub fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// `a + sigma·n` for a random unit direction `n`, normalised: a noisy view of `a`.
pub fn perturb(rng: &mut SplitMix, a: &[f32], sigma: f32) -> Vec<f32> {
    let n = unit(rng.normal_vec(a.len()));
    unit(a.iter().zip(&n).map(|(x, e)| x + sigma * e).collect())
}

/// A smooth random field ℝ² → ℝᴰ (random Fourier features): nearby places get similar
/// descriptors, as overlapping satellite tiles do under a trained encoder.
#[derive(Clone, Debug)]
pub struct DescriptorField {
    freq: Vec<(f64, f64, f64)>,
}

impl DescriptorField {
    /// `dim` features with correlation length about `length_m` metres.
    pub fn new(rng: &mut SplitMix, dim: usize, length_m: f64) -> Self {
        let freq = (0..dim)
            .map(|_| {
                let (fx, fy) = (
                    rng.normal() as f64 / length_m,
                    rng.normal() as f64 / length_m,
                );
                (fx, fy, rng.uniform() * std::f64::consts::TAU)
            })
            .collect();
        DescriptorField { freq }
    }

    /// The descriptor at a place.
    pub fn at(&self, p: LocalPoint) -> Vec<f32> {
        self.freq
            .iter()
            .map(|&(fx, fy, ph)| (fx * p.east_m + fy * p.north_m + ph).cos() as f32)
            .collect()
    }
}
