//! A regular grid of sample nodes, shared by marching cubes and the restore extraction.

use glam::Vec3;

/// Nodes of a regular cubic-cell grid: node `(i, j, k)` sits at `origin + spacing * (i, j, k)`.
/// Values over the grid are stored x-fastest: index `i + nx * (j + ny * k)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Position of node `(0, 0, 0)`.
    pub origin: Vec3,
    /// Distance between neighbouring nodes.
    pub spacing: f32,
    /// Node counts along x, y and z (cells are one fewer).
    pub nodes: [usize; 3],
}

impl GridSpec {
    /// A grid of `nodes_per_axis`³ nodes spanning the cube `[-half_extent, half_extent]³`.
    pub fn cube(half_extent: f32, nodes_per_axis: usize) -> Self {
        let n = nodes_per_axis.max(2);
        Self {
            origin: Vec3::splat(-half_extent),
            spacing: 2.0 * half_extent / (n - 1) as f32,
            nodes: [n; 3],
        }
    }

    /// A grid with node spacing `spacing` covering `[min, max]` (grown to whole cells).
    pub fn covering(min: Vec3, max: Vec3, spacing: f32) -> Self {
        let cells = ((max - min) / spacing).ceil().max(Vec3::ONE);
        Self {
            origin: min,
            spacing,
            nodes: [
                cells.x as usize + 1,
                cells.y as usize + 1,
                cells.z as usize + 1,
            ],
        }
    }

    /// Total number of nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.iter().product()
    }

    /// Flat index of node `(i, j, k)`.
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.nodes[0] * (j + self.nodes[1] * k)
    }

    /// Position of node `(i, j, k)`.
    pub fn position(&self, i: usize, j: usize, k: usize) -> Vec3 {
        self.origin + self.spacing * Vec3::new(i as f32, j as f32, k as f32)
    }

    /// Positions of all nodes in storage order.
    pub fn positions(&self) -> Vec<Vec3> {
        let [nx, ny, nz] = self.nodes;
        let mut out = Vec::with_capacity(self.node_count());
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    out.push(self.position(i, j, k));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_grid_spans_its_extent() {
        let g = GridSpec::cube(0.5, 11);
        assert_eq!(g.node_count(), 1331);
        assert!((g.position(10, 10, 10) - Vec3::splat(0.5)).length() < 1e-6);
        assert_eq!(g.index(1, 2, 3), 1 + 11 * (2 + 11 * 3));
        assert_eq!(g.positions()[g.index(1, 2, 3)], g.position(1, 2, 3));
    }

    #[test]
    fn covering_grid_holds_the_box() {
        let g = GridSpec::covering(Vec3::ZERO, Vec3::new(1.0, 0.5, 0.25), 0.1);
        let far = g.position(g.nodes[0] - 1, g.nodes[1] - 1, g.nodes[2] - 1);
        assert!(far.cmpge(Vec3::new(1.0, 0.5, 0.25) - 1e-5).all());
    }
}
