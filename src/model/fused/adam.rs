//! Adam over flat parameter vectors, step for step the update of burn's `Adam` (and so of
//! PyTorch's): bias-corrected moments, ε added to √v̂ in burn's scaled form.

use serde::{Deserialize, Serialize};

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
