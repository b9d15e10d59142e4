//! Learning-rate schedules as pure functions of the step.

use protocol::run::Schedule;

/// The learning rate of step `step` (0-based) of `total`: constant, or cosine annealing from
/// `base` at step 0 towards 0 at step `total` (PyTorch's `CosineAnnealingLR` with `T_max =
/// total` and `eta_min = 0`, stepped once per iteration).
pub fn learning_rate(schedule: Schedule, base: f64, step: u64, total: u64) -> f64 {
    match schedule {
        Schedule::Constant => base,
        Schedule::Cosine => {
            let t = step.min(total) as f64 / total.max(1) as f64;
            base * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_starts_at_base_halves_at_the_middle_and_ends_at_zero() {
        let lr = |s| learning_rate(Schedule::Cosine, 0.01, s, 100);
        assert_eq!(lr(0), 0.01);
        assert!((lr(50) - 0.005).abs() < 1e-15);
        assert!((lr(25) - 0.01 * 0.5 * (1.0 + (std::f64::consts::PI / 4.0).cos())).abs() < 1e-15);
        assert!(lr(100).abs() < 1e-15);
        assert!(lr(1000).abs() < 1e-15, "clamped past the end");
        assert!((1..100).all(|s| lr(s) < lr(s - 1)), "strictly decreasing");
    }

    #[test]
    fn constant_is_constant() {
        assert!((0..10).all(|s| learning_rate(Schedule::Constant, 1e-3, s, 5) == 1e-3));
    }
}
