//! Restoring one object: the optimisation cores (latent fit, test-time training), the join to
//! the user's fractured part and the extraction of meshes.

pub mod extract;
pub mod fit;
pub mod job;
pub mod join;
pub mod options;
pub mod ttt;
