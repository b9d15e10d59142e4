//! Deterministic parameter initialisation from a seed: the values are drawn on the host from the
//! data layer's SplitMix64 stream, not from the backend's global generator, so the same seed gives
//! the same parameters bit for bit on every backend and whichever thread builds the model.

use burn::module::Param;
use burn::tensor::{Device, Shape, Tensor, TensorData};

use lidar::rng::SplitMix64;

/// `n` standard normal draws (Box–Muller, both outputs used).
pub fn normal(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        // 1 − u ∈ (0, 1]: the logarithm stays finite.
        let r = (-2.0 * (1.0 - rng.next_f64()).ln()).sqrt();
        let t = std::f64::consts::TAU * rng.next_f64();
        out.push((r * t.cos()) as f32);
        out.push((r * t.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// `n` uniform draws in `[-bound, bound)`.
pub fn uniform(rng: &mut SplitMix64, n: usize, bound: f64) -> Vec<f32> {
    (0..n).map(|_| rng.range_f64(-bound, bound) as f32).collect()
}

/// A parameter holding `values` in `shape`.
pub fn param<const D: usize>(
    values: Vec<f32>,
    shape: [usize; D],
    device: &Device,
) -> Param<Tensor<D>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, Shape::new(shape)), device))
}

/// Kaiming-normal with `mode = fan_out` for ReLU networks: `N(0, 2 / fan_out)`. For a sparse
/// convolution kernel `[K, C_in, C_out]`, `fan_out = K · C_out`.
pub fn kaiming_normal_fan_out<const D: usize>(
    rng: &mut SplitMix64,
    shape: [usize; D],
    fan_out: usize,
    device: &Device,
) -> Param<Tensor<D>> {
    let n = shape.iter().product();
    let std = (2.0 / fan_out.max(1) as f64).sqrt() as f32;
    let values = normal(rng, n).into_iter().map(|v| v * std).collect();
    param(values, shape, device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_draws_have_unit_moments_and_repeat() {
        let n = 200_000;
        let v = normal(&mut SplitMix64::new(7), n);
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
        let var = v.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors: 1/√n ≈ 0.0022 for the mean, √(2/n) ≈ 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        assert_eq!(v, normal(&mut SplitMix64::new(7), n));
        assert_ne!(v[..10], normal(&mut SplitMix64::new(8), 10)[..]);
        assert_eq!(normal(&mut SplitMix64::new(1), 3).len(), 3);
    }

    #[test]
    fn uniform_draws_stay_in_bounds() {
        let v = uniform(&mut SplitMix64::new(3), 10_000, 0.25);
        assert!(v.iter().all(|x| (-0.25..0.25).contains(x)));
        let max = v.iter().cloned().fold(f32::MIN, f32::max);
        assert!(max > 0.24, "max {max}: draws should fill the range");
    }
}
