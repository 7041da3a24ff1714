//! Adam over flat parameter vectors, step for step the update of burn's `Adam` (and so of
//! PyTorch's): bias-corrected moments, ε added to √v̂ in burn's scaled form.

use serde::{Deserialize, Serialize};

/// Adam's ε for every optimiser of the project, burn's and this one, in training, latent fit and
/// test-time training: PyTorch's default 1e-8 (burn's default 1e-5 would damp the small
/// gradients of the codes and of the scaled losses).
pub const ADAM_EPSILON: f32 = 1e-8;

/// Adam's state for one flat group of parameters (the networks, or a table of codes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// β₁ (0.9).
    pub beta_1: f32,
    /// β₂ (0.999).
    pub beta_2: f32,
    /// ε; the project uses PyTorch's 1e-8 (burn's default is 1e-5).
    pub epsilon: f32,
    /// Steps taken.
    pub time: usize,
    /// First moments, one per parameter (empty before the first step).
    pub moment_1: Vec<f32>,
    /// Second moments.
    pub moment_2: Vec<f32>,
}

impl Adam {
    /// A fresh optimizer with β 0.9/0.999 and the given ε.
    pub fn new(epsilon: f32) -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
            time: 0,
            moment_1: Vec::new(),
            moment_2: Vec::new(),
        }
    }

    /// The state as bytes for a checkpoint: β₁, β₂, ε (f32), the step count (u64), the moment
    /// length (u64), then both moment vectors (f32), all little-endian.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(28 + 8 * self.moment_1.len());
        for value in [self.beta_1, self.beta_2, self.epsilon] {
            out.extend_from_slice(&value.to_le_bytes());
        }
        out.extend_from_slice(&(self.time as u64).to_le_bytes());
        out.extend_from_slice(&(self.moment_1.len() as u64).to_le_bytes());
        for value in self.moment_1.iter().chain(&self.moment_2) {
            out.extend_from_slice(&value.to_le_bytes());
        }
        out
    }

    /// The state written by [`Adam::to_bytes`], checked against `expected_len` parameters
    /// (a state that has not stepped yet has empty moments).
    pub fn from_bytes(bytes: &[u8], expected_len: usize) -> Result<Self, String> {
        let header = 28;
        if bytes.len() < header {
            return Err("optimizer state is truncated".into());
        }
        let f32_at = |i: usize| f32::from_le_bytes(bytes[i..i + 4].try_into().unwrap_or([0; 4]));
        let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap_or([0; 8]));
        let (beta_1, beta_2, epsilon) = (f32_at(0), f32_at(4), f32_at(8));
        let time = usize::try_from(u64_at(12)).map_err(|_| "bad step count".to_string())?;
        let len = usize::try_from(u64_at(20)).map_err(|_| "bad moment length".to_string())?;
        if len != 0 && len != expected_len {
            return Err(format!(
                "optimizer state for {len} parameters, the model has {expected_len}"
            ));
        }
        if bytes.len() != header + 8 * len {
            return Err("optimizer state has the wrong length".into());
        }
        let values: Vec<f32> = bytes[header..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if !values
            .iter()
            .chain([&beta_1, &beta_2, &epsilon])
            .all(|v| v.is_finite())
        {
            return Err("optimizer state has a non-finite value".into());
        }
        let (moment_1, moment_2) = values.split_at(len);
        Ok(Self {
            beta_1,
            beta_2,
            epsilon,
            time,
            moment_1: moment_1.to_vec(),
            moment_2: moment_2.to_vec(),
        })
    }

    /// One update of `params` by `grads` (same lengths, checked by the caller) at rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f64) {
        debug_assert_eq!(params.len(), grads.len());
        let (b1, b2) = (self.beta_1, self.beta_2);
        if self.time == 0 || self.moment_1.len() != params.len() {
            self.moment_1.clear();
            self.moment_1.resize(params.len(), 0.0);
            self.moment_2.clear();
            self.moment_2.resize(params.len(), 0.0);
            self.time = 0;
        }
        self.time += 1;
        let time = i32::try_from(self.time).unwrap_or(i32::MAX);
        let correction_2 = (1.0 - b2.powi(time)).sqrt();
        let combined = correction_2 / (1.0 - b1.powi(time));
        let epsilon = self.epsilon * correction_2;
        let lr = lr as f32;
        let first_step = self.time == 1;
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grads)
            .zip(self.moment_1.iter_mut())
            .zip(self.moment_2.iter_mut())
        {
            // burn starts the moments at (1 − β)·g rather than β·0 + (1 − β)·g; equal values.
            if first_step {
                *m = g * (1.0 - b1);
                *v = g * g * (1.0 - b2);
            } else {
                *m = *m * b1 + g * (1.0 - b1);
                *v = *v * b2 + g * g * (1.0 - b2);
            }
            *p -= (*m * combined / (v.sqrt() + epsilon)) * lr;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trips_through_bytes_and_damage_is_refused() {
        let mut adam = Adam::new(1e-8);
        let mut params = vec![0.5f32, -1.0, 2.0];
        adam.step(&mut params, &[0.1, -0.2, 0.3], 1e-3);
        adam.step(&mut params, &[0.2, 0.1, -0.3], 1e-3);
        let bytes = adam.to_bytes();
        assert_eq!(Adam::from_bytes(&bytes, 3).unwrap(), adam);
        assert!(Adam::from_bytes(&bytes, 4).is_err());
        assert!(Adam::from_bytes(&bytes[..bytes.len() - 1], 3).is_err());
        assert!(Adam::from_bytes(&bytes[..10], 3).is_err());
        let fresh = Adam::new(1e-8);
        assert_eq!(Adam::from_bytes(&fresh.to_bytes(), 3).unwrap(), fresh);
    }
}
