//! The DeepSDF-style baseline's restoration: its predicted complete shape minus the input F.

use glam::Vec3;
use rayon::prelude::*;

use shapemend::geometry::marching_cubes::marching_cubes_closed;
use shapemend::geometry::winding::WindingNumber;
use shapemend::geometry::{GridSpec, Mesh, Occupancy};
use shapemend::restore::extract::largest_components;
use shapemend::restore::job::JobError;

/// Empty cells kept around the minuend's box, so the difference never touches the grid border.
const MARGIN_CELLS: usize = 2;

/// Fewest nodes along the longest side of a difference's grid.
const MIN_NODES: usize = 8;

/// Share of the largest component below which a piece of the baseline's restoration is dropped,
/// as the restore job drops specks from a predicted restoration.
const MIN_COMPONENT_SHARE: f32 = 0.05;

/// The solid inside `minuend` and outside `subtrahend` (inside by the winding number of each),
/// meshed watertight on a grid over the minuend's box with `nodes_per_axis` nodes along its
/// longest side.
///
/// Which side of each mesh a node lies on is settled block by block: a block of nodes whose
/// bounding sphere no surface enters lies wholly on the side of its centre, so only blocks near
/// a surface are split down to single nodes (the cost grows with the surface area, not the
/// volume). The signed distance `max(d_minuend, −d_subtrahend)` is then computed only at the
/// corners of cells the surface crosses, the only values marching cubes interpolates, and its
/// sign is the inside test's, so the two never disagree.
pub fn difference_mesh(minuend: &Mesh, subtrahend: &Mesh, nodes_per_axis: usize) -> Mesh {
    if minuend.is_empty() {
        return Mesh::default();
    }
    let bounds = minuend.bbox();
    let cells = nodes_per_axis.max(MIN_NODES) - 1;
    let spacing = bounds.longest_side().max(f32::MIN_POSITIVE) / (cells - 2 * MARGIN_CELLS) as f32;
    let margin = Vec3::splat(spacing * MARGIN_CELLS as f32);
    let covering = GridSpec::covering(bounds.min - margin, bounds.max + margin, spacing);
    // Whole top blocks on every axis; the extra nodes lie outside the minuend anyway.
    let grid = GridSpec {
        nodes: covering.nodes.map(|n| n.div_ceil(TOP_BLOCK) * TOP_BLOCK),
        ..covering
    };
    let sides = Sides {
        grid,
        outer: WindingNumber::new(minuend),
        inner: WindingNumber::new(subtrahend),
    };
    let flags = sides.classify();
    let inside: Vec<bool> = flags.iter().map(|&f| inside_difference(f)).collect();
    let band = crossing_nodes(&grid, &inside);
    let band_values: Vec<f32> = band
        .par_iter()
        .with_min_len(256)
        .map(|&index| sides.band_value(index, flags[index]))
        .collect();
    let mut values: Vec<f32> = inside
        .iter()
        .map(|&inside| if inside { spacing } else { -spacing })
        .collect();
    for (&index, value) in band.iter().zip(band_values) {
        values[index] = value;
    }
    marching_cubes_closed(&grid, &values, 0.0)
}

/// Nodes per side of the blocks the classification starts from (a power of two).
const TOP_BLOCK: usize = 16;

/// Node flag: inside the minuend.
const IN_OUTER: u8 = 1;
/// Node flag: inside the subtrahend (meaningful with [`INNER_KNOWN`]).
const IN_INNER: u8 = 2;
/// Node flag: the subtrahend side was determined (it is only needed inside the minuend).
const INNER_KNOWN: u8 = 4;

fn inside_difference(flags: u8) -> bool {
    flags & IN_OUTER != 0 && flags & IN_INNER == 0
}

/// The grid and the inside tests of both meshes.
struct Sides {
    grid: GridSpec,
    outer: WindingNumber,
    inner: WindingNumber,
}

impl Sides {
    /// Flags of every node (x-fastest), top blocks in parallel.
    fn classify(&self) -> Vec<u8> {
        let blocks = self.grid.nodes.map(|n| n / TOP_BLOCK);
        let block_count = blocks[0] * blocks[1] * blocks[2];
        let per_block: Vec<Vec<u8>> = (0..block_count)
            .into_par_iter()
            .map(|b| {
                let origin = [
                    b % blocks[0] * TOP_BLOCK,
                    b / blocks[0] % blocks[1] * TOP_BLOCK,
                    b / (blocks[0] * blocks[1]) * TOP_BLOCK,
                ];
                let mut local = vec![0u8; TOP_BLOCK.pow(3)];
                self.resolve(origin, origin, TOP_BLOCK, &mut local);
                local
            })
            .collect();
        let mut flags = vec![0u8; self.grid.node_count()];
        for (b, local) in per_block.iter().enumerate() {
            let origin = [
                b % blocks[0] * TOP_BLOCK,
                b / blocks[0] % blocks[1] * TOP_BLOCK,
                b / (blocks[0] * blocks[1]) * TOP_BLOCK,
            ];
            for k in 0..TOP_BLOCK {
                for j in 0..TOP_BLOCK {
                    let from = TOP_BLOCK * (j + TOP_BLOCK * k);
                    let to = self.grid.index(origin[0], origin[1] + j, origin[2] + k);
                    flags[to..to + TOP_BLOCK].copy_from_slice(&local[from..from + TOP_BLOCK]);
                }
            }
        }
        flags
    }

    /// Sets the flags of the `size`³ nodes from global node `start` (inside the top block at
    /// `top`, whose flags `local` holds).
    fn resolve(&self, top: [usize; 3], start: [usize; 3], size: usize, local: &mut [u8]) {
        let fill = |flags: u8, local: &mut [u8]| {
            for k in 0..size {
                for j in 0..size {
                    let row = start[0] - top[0]
                        + TOP_BLOCK * (start[1] - top[1] + j + TOP_BLOCK * (start[2] - top[2] + k));
                    local[row..row + size].fill(flags);
                }
            }
        };
        if size <= 2 {
            for k in 0..size {
                for j in 0..size {
                    for i in 0..size {
                        let node = [start[0] + i, start[1] + j, start[2] + k];
                        let p = self.grid.position(node[0], node[1], node[2]);
                        let local_index = node[0] - top[0]
                            + TOP_BLOCK * (node[1] - top[1] + TOP_BLOCK * (node[2] - top[2]));
                        local[local_index] = self.point_flags(p);
                    }
                }
            }
            return;
        }
        let first = self.grid.position(start[0], start[1], start[2]);
        let half_span = 0.5 * self.grid.spacing * (size - 1) as f32;
        let centre = first + Vec3::splat(half_span);
        // Every node of the block lies within this distance of its centre.
        let reach = half_span * 3f32.sqrt() * 1.001 + 1e-7;
        if self.outer.closest_point(centre).1 > reach {
            if !self.outer.contains(centre) {
                fill(0, local);
                return;
            }
            if self.inner.closest_point(centre).1 > reach {
                fill(self.point_flags(centre), local);
                return;
            }
        }
        let half = size / 2;
        for corner in 0..8 {
            let child = [
                start[0] + half * (corner & 1),
                start[1] + half * (corner >> 1 & 1),
                start[2] + half * (corner >> 2 & 1),
            ];
            self.resolve(top, child, half, local);
        }
    }

    /// Flags of one point; the subtrahend is asked only inside the minuend.
    fn point_flags(&self, p: Vec3) -> u8 {
        if !self.outer.contains(p) {
            return 0;
        }
        if self.inner.contains(p) {
            IN_OUTER | IN_INNER | INNER_KNOWN
        } else {
            IN_OUTER | INNER_KNOWN
        }
    }

    /// The value marching cubes reads at a band node: minus the signed distance of the
    /// difference, with the sign of the node's flags.
    fn band_value(&self, index: usize, flags: u8) -> f32 {
        let [nx, ny, _] = self.grid.nodes;
        let p = self
            .grid
            .position(index % nx, index / nx % ny, index / (nx * ny));
        let in_outer = flags & IN_OUTER != 0;
        let in_inner = if flags & INNER_KNOWN != 0 {
            flags & IN_INNER != 0
        } else {
            self.inner.contains(p)
        };
        let signed = |inside: bool, distance: f32| if inside { -distance } else { distance };
        let outer = signed(in_outer, self.outer.closest_point(p).1);
        let inner = signed(in_inner, self.inner.closest_point(p).1);
        let value = -outer.max(-inner);
        // Marching cubes reads "inside" as a positive value.
        if inside_difference(flags) {
            value.max(f32::MIN_POSITIVE)
        } else {
            value.min(0.0)
        }
    }
}

/// Nodes that are a corner of at least one cell whose corners are not all on one side, in
/// increasing index order.
fn crossing_nodes(grid: &GridSpec, inside: &[bool]) -> Vec<usize> {
    let [nx, ny, nz] = grid.nodes;
    let mut marked = vec![false; inside.len()];
    for k in 0..nz.saturating_sub(1) {
        for j in 0..ny.saturating_sub(1) {
            for i in 0..nx.saturating_sub(1) {
                let corners = [
                    grid.index(i, j, k),
                    grid.index(i + 1, j, k),
                    grid.index(i, j + 1, k),
                    grid.index(i + 1, j + 1, k),
                    grid.index(i, j, k + 1),
                    grid.index(i + 1, j, k + 1),
                    grid.index(i, j + 1, k + 1),
                    grid.index(i + 1, j + 1, k + 1),
                ];
                let first = inside[corners[0]];
                if corners.iter().any(|&c| inside[c] != first) {
                    for c in corners {
                        marked[c] = true;
                    }
                }
            }
        }
    }
    (0..marked.len()).filter(|&i| marked[i]).collect()
}

/// The baseline's restoration from its extracted complete shape and the input F (both in the
/// caller's frame): the difference at `nodes_per_axis` over C's box, without specks.
pub(super) fn baseline_restoration(
    complete: &Mesh,
    fractured: &Mesh,
    nodes_per_axis: usize,
) -> Result<Mesh, JobError> {
    let difference = difference_mesh(complete, fractured, nodes_per_axis);
    let kept = largest_components(&difference, MIN_COMPONENT_SHARE);
    if kept.is_empty() {
        Err(JobError::EmptyResult)
    } else {
        Ok(kept)
    }
}
