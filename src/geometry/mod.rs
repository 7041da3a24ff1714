//! Geometry that every later stage stands on: meshes, file formats, the caller ⇄ model transform,
//! the inside test (generalised winding numbers), point sampling, marching cubes and metrics.

pub mod grid;
pub mod io;
pub mod marching_cubes;
pub mod mesh;
pub mod metrics;
pub mod point_grid;
pub mod sampling;
pub mod transform;
pub mod winding;

pub use grid::GridSpec;
pub use mesh::{Aabb, Mesh};
pub use transform::{Similarity, UpAxis};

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

/// A solid with a signed distance-like field: negative inside, positive outside, zero on the
/// surface, and with magnitude close to (or a lower bound of) the Euclidean distance near the
/// surface, so marching cubes can place vertices by interpolation.
///
/// Procedural shapes and fracture tools implement it from their implicit functions, meshes from
/// the closest-point distance signed by the winding number.
pub trait Solid: Occupancy {
    /// Signed distance-like value at `p` (negative inside).
    fn signed_distance(&self, p: Vec3) -> f32;

    /// Signed values for many points; implementations may override this with a batched query.
    fn signed_distances(&self, points: &[Vec3]) -> Vec<f32> {
        use rayon::prelude::*;
        points
            .par_iter()
            .map(|&p| self.signed_distance(p))
            .collect()
    }

    /// A box that holds the whole solid.
    fn bounds(&self) -> Aabb;
}
