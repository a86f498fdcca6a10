//! Value normalisation as in MAPPO's `ValueNorm` (marlbenchmark/on-policy,
//! `onpolicy/utils/valuenorm.py`): running mean and mean of squares with an exponential moving
//! average (beta 0.99999), a debiasing term, epsilon 1e-5 and the variance clamped at 1e-2. The
//! value head predicts normalised returns; predictions are denormalised for GAE.

use serde::{Deserialize, Serialize};

/// Running statistics of the returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    beta: f64,
    epsilon: f64,
    running_mean: f64,
    running_mean_sq: f64,
    debiasing: f64,
}

impl ValueNorm {
    /// Fresh statistics with moving-average weight `beta`.
    pub fn new(beta: f64) -> Self {
        Self {
            beta,
            epsilon: 1e-5,
            running_mean: 0.0,
            running_mean_sq: 0.0,
            debiasing: 0.0,
        }
    }

    /// Debiased mean and variance.
    pub fn mean_var(&self) -> (f64, f64) {
        let d = self.debiasing.max(self.epsilon);
        let mean = self.running_mean / d;
        let mean_sq = self.running_mean_sq / d;
        (mean, (mean_sq - mean * mean).max(1e-2))
    }

    /// Folds in a batch of returns.
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
        let mean_sq = xs.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>() / n;
        let b = self.beta;
        self.running_mean = b * self.running_mean + (1.0 - b) * mean;
        self.running_mean_sq = b * self.running_mean_sq + (1.0 - b) * mean_sq;
        self.debiasing = b * self.debiasing + (1.0 - b);
    }

    /// Raw return to normalised units.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, v) = self.mean_var();
        ((x as f64 - m) / v.sqrt()) as f32
    }

    /// Normalised units back to raw returns.
    pub fn denormalize(&self, x: f32) -> f32 {
        let (m, v) = self.mean_var();
        (x as f64 * v.sqrt() + m) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn debiased_statistics_match_hand_computed_values() {
        let mut n = ValueNorm::new(0.9);
        n.update(&[1.0, 3.0]); // mean 2, mean_sq 5
                               // running: 0.2, 0.5, debias 0.1 -> mean 2, var 5 - 4 = 1.
        let (m, v) = n.mean_var();
        assert!((m - 2.0).abs() < 1e-9 && (v - 1.0).abs() < 1e-9);
        n.update(&[4.0]); // running mean 0.18 + 0.4 = 0.58, sq 0.45 + 1.6 = 2.05, debias 0.19
        let (m, v) = n.mean_var();
        assert!((m - 0.58 / 0.19).abs() < 1e-9);
        assert!((v - (2.05 / 0.19 - (0.58f64 / 0.19).powi(2))).abs() < 1e-9);
        let x = 5.0;
        assert!((n.denormalize(n.normalize(x)) - x).abs() < 1e-5);
    }

    #[test]
    fn variance_is_clamped() {
        let mut n = ValueNorm::new(0.99);
        n.update(&[1.0, 1.0]);
        assert_eq!(n.mean_var().1, 1e-2);
    }
}
