//! The crate's inside test: generalised winding numbers (Jacobson et al. 2013), evaluated fast
//! with the hierarchical far-field expansion of Barill et al. 2018, "Fast winding numbers for soups
//! and clouds", plus BVH closest points for a signed distance.
//!
//! The winding number of a point is the signed solid angle the surface subtends there, over 4π:
//! 1 inside a closed outward-oriented mesh, 0 outside, and a smooth, meaningful value in between
//! for open, self-intersecting, multi-part or inconsistently oriented meshes, which is why it is
//! the one inside test every stage uses. Each BVH node stores the Taylor moments of its triangles
//! about their area-weighted centroid (through the fourth, two more than the paper: see the
//! `expansion` module for why); a node whose centroid is more than β times its radius away is
//! summed from the expansion, nearer nodes are opened, and leaves are summed exactly.

mod bvh;
mod expansion;
mod triangle;

#[cfg(test)]
mod tests;

use std::f32::consts::PI;

use glam::Vec3;
use rayon::prelude::*;

use self::bvh::{Bvh, STACK_CAPACITY};
use self::expansion::{Expansion, WindingNode};
use self::triangle::{closest_point_on_triangle, solid_angle, solid_angle_f64};
use super::mesh::{Aabb, Mesh};
use super::{Occupancy, Solid};

/// Default opening parameter β: a node is summed from its expansion when the query is farther
/// than β times the node's radius from its centroid. Barill et al. use 2 with a three-moment
/// series; with the five-moment one used here, 2.5 keeps the worst |fast − exact| measured in and
/// around the test meshes (near-surface points included) at about 4e-4, inside the 1e-3 budget.
pub const DEFAULT_BETA: f32 = 2.5;

/// Batched queries hand rayon at least this many points per task, so scheduling costs stay small
/// next to the work.
const MIN_POINTS_PER_TASK: usize = 256;

/// Generalised winding numbers and signed distances of one triangle mesh.
///
/// Owns a reordered copy of the triangles, its BVH and the per-node moments, so it is
/// `Send + Sync`, can be shared across threads and outlives the mesh it was built from. Results do
/// not depend on the number of threads: every point is evaluated on its own, in a fixed order.
#[derive(Debug, Clone)]
pub struct WindingNumber {
    bvh: Bvh,
    /// Per BVH node, in the same order: acceptance test and links, then expansion coefficients.
    winding_nodes: Vec<WindingNode>,
    expansions: Vec<Expansion>,
    beta: f32,
    bounds: Aabb,
}

impl WindingNumber {
    /// Builds the evaluator with the default opening parameter [`DEFAULT_BETA`].
    pub fn new(mesh: &Mesh) -> Self {
        Self::with_beta(mesh, DEFAULT_BETA)
    }

    /// Builds the evaluator with opening parameter `beta`: larger is more accurate and slower.
    ///
    /// The expansion converges only outside a node's radius, so values below 1 are raised to 1;
    /// NaN means the default; `f32::INFINITY` never uses the expansion (exact, via the BVH).
    /// Triangles whose indices fall outside the vertex array are skipped (a [`Mesh::validate`]d
    /// mesh has none).
    pub fn with_beta(mesh: &Mesh, beta: f32) -> Self {
        let beta = if beta.is_nan() {
            DEFAULT_BETA
        } else {
            beta.max(1.0)
        };
        let vertex = |i: u32| mesh.positions.get(i as usize).map(|&p| Vec3::from(p));
        let triangles: Vec<[Vec3; 3]> = mesh
            .triangles
            .iter()
            .filter_map(|&[a, b, c]| Some([vertex(a)?, vertex(b)?, vertex(c)?]))
            .collect();
        let bounds = Aabb::from_points(triangles.iter().flatten().copied());
        let bvh = Bvh::build(triangles);
        let (winding_nodes, expansions) = expansion::expansions(&bvh, beta);
        Self {
            bvh,
            winding_nodes,
            expansions,
            beta,
            bounds: if mesh.triangles.is_empty() {
                mesh.bbox()
            } else {
                bounds
            },
        }
    }

    /// The opening parameter in use.
    pub fn beta(&self) -> f32 {
        self.beta
    }

    /// Number of triangles the evaluator holds.
    pub fn triangle_count(&self) -> usize {
        self.bvh.triangles.len()
    }

    /// Number of BVH nodes (0 for an empty mesh).
    pub fn node_count(&self) -> usize {
        self.bvh.nodes.len()
    }

    /// Fast generalised winding number at `p`: about 1 inside a closed outward mesh, 0 outside,
    /// 0 everywhere for an empty mesh.
    pub fn winding_number(&self, p: Vec3) -> f32 {
        let nodes = &self.winding_nodes;
        if nodes.is_empty() {
            return 0.0;
        }
        let mut total = 0.0f32;
        let mut stack = [0u32; STACK_CAPACITY];
        let mut len = 1;
        while len > 0 {
            len -= 1;
            let index = stack[len] as usize;
            let node = &nodes[index];
            let offset = node.center - p;
            if offset.length_squared() > node.far_distance_sq {
                total += self.expansions[index].solid_angle(offset);
            } else if node.leaf_count > 0 {
                let range = node.link as usize..(node.link + node.leaf_count) as usize;
                total += self.bvh.triangles[range]
                    .iter()
                    .map(|corners| solid_angle(p, corners))
                    .sum::<f32>();
            } else {
                stack[len] = node.link;
                stack[len + 1] = node.link + 1;
                len += 2;
            }
        }
        total / (4.0 * PI)
    }

    /// [`WindingNumber::winding_number`] of every point, in parallel; the same values for any
    /// number of threads.
    pub fn winding_numbers(&self, points: &[Vec3]) -> Vec<f32> {
        points
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&p| self.winding_number(p))
            .collect()
    }

    /// Brute-force winding number: every triangle's exact solid angle, summed in `f64`. For tests
    /// and validation; linear in the triangle count.
    pub fn exact_winding_number(&self, p: Vec3) -> f32 {
        let q = p.as_dvec3();
        let total: f64 = self
            .bvh
            .triangles
            .iter()
            .map(|corners| solid_angle_f64(q, corners))
            .sum();
        (total / (4.0 * std::f64::consts::PI)) as f32
    }

    /// Closest point of the surface to `p` and its distance. For an empty mesh there is no
    /// surface: `(p, f32::INFINITY)`.
    pub fn closest_point(&self, p: Vec3) -> (Vec3, f32) {
        let (_, point, distance) = self.closest_triangle(p);
        (point, distance)
    }

    /// The triangles in the evaluator's own order (the order [`WindingNumber::closest_triangle`]
    /// indexes), as corner triples.
    pub fn triangles(&self) -> &[[Vec3; 3]] {
        &self.bvh.triangles
    }

    /// Index (into [`WindingNumber::triangles`]) of the triangle nearest to `p`, the closest
    /// point on it and its distance. For an empty mesh: `(usize::MAX, p, f32::INFINITY)`.
    pub fn closest_triangle(&self, p: Vec3) -> (usize, Vec3, f32) {
        let nodes = &self.bvh.nodes;
        let mut best_triangle = usize::MAX;
        let mut best_point = p;
        let mut best_distance_sq = f32::INFINITY;
        if nodes.is_empty() {
            return (best_triangle, best_point, best_distance_sq);
        }
        let mut stack = [0u32; STACK_CAPACITY];
        let mut len = 1;
        while len > 0 {
            len -= 1;
            let node = &nodes[stack[len] as usize];
            // Pushed before the best distance shrank; it may no longer be worth opening.
            if node.bounds.distance_squared(p) >= best_distance_sq {
                continue;
            }
            if node.is_leaf() {
                let range = node.first as usize..(node.first + node.count) as usize;
                for (index, corners) in range.clone().zip(&self.bvh.triangles[range]) {
                    let candidate = closest_point_on_triangle(p, corners);
                    let distance_sq = candidate.distance_squared(p);
                    if distance_sq < best_distance_sq {
                        best_distance_sq = distance_sq;
                        best_point = candidate;
                        best_triangle = index;
                    }
                }
                continue;
            }
            let (left, right) = (node.left, node.left + 1);
            let left_sq = nodes[left as usize].bounds.distance_squared(p);
            let right_sq = nodes[right as usize].bounds.distance_squared(p);
            // The nearer child goes on top, so it is searched first and shrinks the bound sooner.
            let (near, near_sq, far, far_sq) = if left_sq <= right_sq {
                (left, left_sq, right, right_sq)
            } else {
                (right, right_sq, left, left_sq)
            };
            if far_sq < best_distance_sq {
                stack[len] = far;
                len += 1;
            }
            if near_sq < best_distance_sq {
                stack[len] = near;
                len += 1;
            }
        }
        (best_triangle, best_point, best_distance_sq.sqrt())
    }

    /// Inside: the winding number's magnitude is at least ½. The magnitude, not the sign, so a
    /// mesh whose triangles all face inwards (common in downloaded files) has the same inside.
    pub fn is_inside(&self, p: Vec3) -> bool {
        self.winding_number(p).abs() >= 0.5
    }

    /// Distance to the surface, negative inside ([`WindingNumber::is_inside`]). `+∞`
    /// everywhere for an empty mesh.
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        let (_, distance) = self.closest_point(p);
        if self.is_inside(p) {
            -distance
        } else {
            distance
        }
    }
}

impl Occupancy for WindingNumber {
    fn contains(&self, p: Vec3) -> bool {
        self.is_inside(p)
    }

    fn contains_batch(&self, points: &[Vec3]) -> Vec<bool> {
        points
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&p| self.is_inside(p))
            .collect()
    }
}

impl Solid for WindingNumber {
    fn signed_distance(&self, p: Vec3) -> f32 {
        WindingNumber::signed_distance(self, p)
    }

    fn signed_distances(&self, points: &[Vec3]) -> Vec<f32> {
        points
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&p| WindingNumber::signed_distance(self, p))
            .collect()
    }

    /// The mesh's bounding box (empty for a mesh without vertices).
    fn bounds(&self) -> Aabb {
        self.bounds
    }
}
