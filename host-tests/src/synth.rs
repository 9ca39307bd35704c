//! Deterministic synthetic descriptors, for tests that need many realistic-looking
//! vectors without an encoder.

use ceusp_edge::geo::LocalPoint;

/// The tests' generator: the sim's (`rand_xoshiro`'s SplitMix64, the same on every
/// platform). `Rng::from_state(seed)` starts from `seed` as it is; `f64` is uniform in [0, 1).
pub use ceusp_sim::rng::Rng;

/// A standard normal sample (the sim's Box–Muller), as `f32`.
pub fn normal(rng: &mut Rng) -> f32 {
    rng.normal() as f32
}

/// `d` standard normal components.
pub fn normal_vec(rng: &mut Rng, d: usize) -> Vec<f32> {
    (0..d).map(|_| normal(rng)).collect()
}

/// `v / ‖v‖`.
pub fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// `a + sigma·n` for a random unit direction `n`, normalised: a noisy view of `a`.
pub fn perturb(rng: &mut Rng, a: &[f32], sigma: f32) -> Vec<f32> {
    let n = unit(normal_vec(rng, a.len()));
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
    pub fn new(rng: &mut Rng, dim: usize, length_m: f64) -> Self {
        let freq = (0..dim)
            .map(|_| {
                let (fx, fy) = (normal(rng) as f64 / length_m, normal(rng) as f64 / length_m);
                (fx, fy, rng.f64() * std::f64::consts::TAU)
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
