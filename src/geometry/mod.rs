//! Geometry that every later stage stands on: meshes, file formats, the caller ⇄ model transform,
//! the inside test (generalised winding numbers), point sampling, marching cubes and metrics.

pub mod grid;
pub mod io;
pub mod marching_cubes;
pub mod mesh;
pub mod metrics;
pub mod sampling;
pub mod transform;
pub mod winding;

pub use grid::GridSpec;
pub use mesh::{Aabb, Mesh};

use glam::Vec3;

/// Anything that can say whether a point is inside a solid.
///
/// Procedural shapes answer exactly from their implicit function, meshes through the generalised
/// winding number, fracture tools from their noisy primitive. `Sync` because batches are evaluated
/// in parallel.
pub trait Occupancy: Sync {
    /// True where `p` lies inside the solid.
    fn contains(&self, p: Vec3) -> bool;

    /// Inside test for many points; implementations may override this with a faster batched query.
    fn contains_batch(&self, points: &[Vec3]) -> Vec<bool> {
        use rayon::prelude::*;
        points.par_iter().map(|&p| self.contains(p)).collect()
    }
}
