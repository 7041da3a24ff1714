//! Restoring one object: the optimisation cores (latent fit, test-time training).

pub mod extract;
pub mod fit;
pub mod job;
pub mod ttt;
