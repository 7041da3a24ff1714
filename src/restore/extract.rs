//! Meshes from predicted occupancies: multi-resolution iso-surface extraction (MISE) of a part
//! (C, F or R) and the clearance offset that makes a restoration printable.
//!
//! The occupancy comes from a caller-supplied evaluator (the networks, in the restore pipeline), so
//! this module knows nothing about burn. Network evaluations dominate the cost of extraction, and
//! almost all nodes of a 257³ grid are far from the surface, so [`extract_multires`] follows MISE
//! (Mescheder et al., "Occupancy Networks", 2019): evaluate a coarse grid, then repeatedly halve
//! the spacing only in cells that may hold surface, fill the other nodes by trilinear
//! interpolation from the coarser level, and run marching cubes once on the finished field.
//! [`extract_dense`] evaluates every node and is the reference it is tested against.
//!
//! [`largest_components`] drops the floating specks a decoder leaves, and [`offset_solid_mesh`]
//! grows or shrinks a closed part by a clearance, re-meshing the shifted distance level set.

use glam::Vec3;
use thiserror::Error;

use crate::geometry::marching_cubes::{marching_cubes_closed, mesh_solid};
use crate::geometry::mesh::MeshError;
use crate::geometry::transform::MODEL_DOMAIN_HALF_EXTENT;
use crate::geometry::winding::WindingNumber;
use crate::geometry::{Aabb, GridSpec, Mesh, Occupancy, Solid};

/// Largest accepted nodes-per-axis: the field costs 5 bytes per node (value and a flag), so
/// 1025³ already needs 5.4 GB.
pub const MAX_RESOLUTION: usize = 1025;

/// Why an extraction or an offset did not produce a mesh.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ExtractError {
    /// A configuration value is out of range.
    #[error("invalid extraction settings: {0}")]
    InvalidConfig(&'static str),
    /// The evaluator answered a batch with the wrong number of values.
    #[error("the occupancy evaluator returned {got} values for {expected} points")]
    EvaluatorLength {
        /// Points in the batch.
        expected: usize,
        /// Values returned.
        got: usize,
    },
    /// The evaluator returned NaN or an infinity (a diverged network, typically).
    #[error("the occupancy at ({}, {}, {}) is not finite", point[0], point[1], point[2])]
    NonFiniteOccupancy {
        /// Model-frame point whose value was not finite.
        point: [f32; 3],
    },
    /// The field never crosses the iso level inside the domain: there is no surface.
    #[error("the extracted surface is empty")]
    Empty,
    /// The progress callback asked to stop.
    #[error("extraction cancelled")]
    Cancelled,
    /// The mesh handed to an offset is not a valid mesh.
    #[error("invalid mesh: {0}")]
    InvalidMesh(#[from] MeshError),
    /// The grid would need more memory than the machine has available (or than
    /// `SHAPEMEND_MEMORY_LIMIT_MB` allows), so it is refused before anything is allocated.
    #[error(
        "a grid of {nodes} nodes needs about {needed_mb} MB, more than the {available_mb} MB available"
    )]
    TooLarge {
        /// Nodes of the grid.
        nodes: usize,
        /// Estimated bytes the extraction needs, in MB.
        needed_mb: u64,
        /// The memory it may use, in MB.
        available_mb: u64,
    },
}

/// Bytes an extraction holds per grid node: the f32 field, the evaluated flags, the refinement
/// masks and marching cubes' per-layer tables, rounded up.
const BYTES_PER_GRID_NODE: u64 = 8;

/// Environment variable capping the memory (in MB) a grid may plan for; without it, the
/// machine's available memory (`MemAvailable` of /proc/meminfo) is the cap, and where that is
/// unknown nothing is checked.
pub const MEMORY_LIMIT_VARIABLE: &str = "SHAPEMEND_MEMORY_LIMIT_MB";

/// The memory a grid may use, in MB: [`MEMORY_LIMIT_VARIABLE`] when set to a number, else the
/// available memory, else None (no check).
fn memory_budget_mb() -> Option<u64> {
    if let Some(limit) = std::env::var(MEMORY_LIMIT_VARIABLE)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
    {
        return Some(limit);
    }
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024)
}

/// Refuses a grid of `nodes` nodes whose estimated memory exceeds `budget_mb` (None: no check).
fn check_grid_memory(nodes: usize, budget_mb: Option<u64>) -> Result<(), ExtractError> {
    let Some(available_mb) = budget_mb else {
        return Ok(());
    };
    let needed_mb = (nodes as u64).saturating_mul(BYTES_PER_GRID_NODE) >> 20;
    if needed_mb > available_mb {
        return Err(ExtractError::TooLarge {
            nodes,
            needed_mb,
            available_mb,
        });
    }
    Ok(())
}

/// Settings of an extraction over the cube `[-half_extent, half_extent]³` of the model frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtractConfig {
    /// Nodes per axis of the final grid (257 is the "256³" of METHOD.md §7). MISE needs
    /// `resolution - 1` to be `coarse cells · 2^levels`; see [`ExtractConfig::refinement_levels`].
    pub resolution: usize,
    /// Smallest acceptable nodes per axis of the first, fully evaluated MISE level (e.g. 33).
    /// Coarser starts cost fewer evaluations but may step over thin parts whose occupancy never
    /// comes near the iso level at a coarse node.
    pub coarse_resolution: usize,
    /// Half the edge of the cube that is meshed, in model units.
    pub half_extent: f32,
    /// Occupancy level of the surface; inside is where the occupancy is greater.
    pub iso: f32,
    /// Largest number of points handed to the evaluator in one call.
    pub batch: usize,
    /// A cell whose corner occupancies all lie within this distance of `iso` is refined even
    /// without a sign change: a soft occupancy that nearly reaches the iso level between nodes
    /// is how a thin plate or rod shows at a coarse level.
    pub near_iso_margin: f32,
}

impl Default for ExtractConfig {
    fn default() -> Self {
        Self {
            resolution: 257,
            coarse_resolution: 33,
            half_extent: MODEL_DOMAIN_HALF_EXTENT,
            iso: 0.5,
            batch: 65_536,
            near_iso_margin: 0.3,
        }
    }
}

impl ExtractConfig {
    /// The final grid: `resolution`³ nodes spanning the cube.
    pub fn grid(&self) -> GridSpec {
        GridSpec::cube(self.half_extent, self.resolution)
    }

    /// How many times MISE halves the spacing after the coarse level: the largest `L` with
    /// `(resolution - 1)` divisible by `2^L` and the coarse level keeping at least
    /// `coarse_resolution` nodes per axis. Zero (a dense evaluation) when `resolution - 1` is odd
    /// or `coarse_resolution >= resolution`.
    pub fn refinement_levels(&self) -> usize {
        let cells = self.resolution.saturating_sub(1);
        let min_coarse_cells = self.coarse_resolution.saturating_sub(1).max(1);
        let mut levels = 0;
        while levels + 2 < usize::BITS as usize
            && cells.is_multiple_of(2 << levels)
            && cells / (2 << levels) >= min_coarse_cells
        {
            levels += 1;
        }
        levels
    }

    fn validate(&self) -> Result<(), ExtractError> {
        if !(2..=MAX_RESOLUTION).contains(&self.resolution) {
            return Err(ExtractError::InvalidConfig(
                "resolution must be between 2 and MAX_RESOLUTION nodes per axis",
            ));
        }
        if self.coarse_resolution < 2 {
            return Err(ExtractError::InvalidConfig(
                "coarse_resolution must be at least 2 nodes per axis",
            ));
        }
        if !(self.half_extent.is_finite() && self.half_extent > 0.0) {
            return Err(ExtractError::InvalidConfig(
                "half_extent must be positive and finite",
            ));
        }
        if !self.iso.is_finite() {
            return Err(ExtractError::InvalidConfig("iso must be finite"));
        }
        if self.batch == 0 {
            return Err(ExtractError::InvalidConfig("batch must be at least 1"));
        }
        if !(self.near_iso_margin.is_finite() && self.near_iso_margin >= 0.0) {
            return Err(ExtractError::InvalidConfig(
                "near_iso_margin must be finite and not negative",
            ));
        }
        check_grid_memory(self.grid().node_count(), memory_budget_mb())
    }
}

/// A surface extracted from an occupancy field.
#[derive(Debug, Clone, PartialEq)]
pub struct Extraction {
    /// The iso-surface in the model frame: welded, closed and outward-oriented (the domain's
    /// boundary counts as outside, so a part touching it is capped there).
    pub mesh: Mesh,
    /// Points handed to the evaluator.
    pub evaluations: usize,
    /// Points a dense evaluation of the same grid needs (`resolution`³), for comparison.
    pub dense_evaluations: usize,
}

/// The occupancy evaluator: model-frame points in, occupancies in `[0, 1]` out, one per point.
pub type Evaluator<'a> = dyn FnMut(&[Vec3]) -> Vec<f32> + 'a;

/// Progress callback: `(steps done, total steps)`; returning `false` cancels.
pub type Progress<'a> = dyn FnMut(usize, usize) -> bool + 'a;

/// Evaluates every node of the final grid, then meshes. The reference for [`extract_multires`];
/// `evaluations == dense_evaluations`.
pub fn extract_dense(
    config: &ExtractConfig,
    eval: &mut Evaluator<'_>,
) -> Result<Extraction, ExtractError> {
    config.validate()?;
    let (grid, values, evaluations) = dense_field(config, eval)?;
    finish(config, &grid, &values, evaluations)
}

/// Whether `mesh` (extracted with `config`, model frame) comes within one grid spacing of the
/// meshed cube's boundary: the surface was closed there by the cube, not by the field, so the
/// shape the networks predict continues past the model domain and is cut off.
pub fn reaches_domain_edge(mesh: &Mesh, config: &ExtractConfig) -> bool {
    let spacing = config.grid().spacing;
    let inner = config.half_extent - spacing;
    mesh.positions
        .iter()
        .any(|v| Vec3::from(*v).abs().max_element() >= inner)
}

/// Multi-resolution extraction (MISE): the same mesh as [`extract_dense`] wherever the coarse
/// levels found the surface, for a small fraction of the evaluations.
///
/// Steps, each reported to `progress` when done (after a first `(0, total)` call, so a job can
/// be cancelled before any work): the coarse level, every refinement level, and meshing;
/// `total = refinement_levels + 2`. Cancellation is checked between steps.
///
/// A cell of the current level is refined when its corners straddle `iso`, or all lie within
/// `near_iso_margin` of it; the refined set is then dilated by one cell in all 26 directions, so
/// surface that enters a neighbouring cell between its corners is followed too. Only nodes not
/// yet evaluated are sent to the evaluator. Nodes of the finer level outside refined cells take
/// the trilinear interpolation of the coarser level, so marching cubes sees one complete field
/// (and therefore closes the surface); inside a cell whose coarse corners all lie on one side
/// of `iso` the interpolated values do too, so interpolation invents no surface.
pub fn extract_multires(
    config: &ExtractConfig,
    eval: &mut Evaluator<'_>,
    progress: &mut Progress<'_>,
) -> Result<Extraction, ExtractError> {
    config.validate()?;
    let total = config.refinement_levels() + 2;
    let (grid, values, evaluations) = mise_field(config, eval, &mut |step| {
        if progress(step, total) {
            Ok(())
        } else {
            Err(ExtractError::Cancelled)
        }
    })?;
    let extraction = finish(config, &grid, &values, evaluations)?;
    if !progress(total, total) {
        return Err(ExtractError::Cancelled);
    }
    Ok(extraction)
}

/// Meshes a finished field and rejects an empty surface.
fn finish(
    config: &ExtractConfig,
    grid: &GridSpec,
    values: &[f32],
    evaluations: usize,
) -> Result<Extraction, ExtractError> {
    let mesh = marching_cubes_closed(grid, values, config.iso);
    if mesh.is_empty() {
        return Err(ExtractError::Empty);
    }
    Ok(Extraction {
        mesh,
        evaluations,
        dense_evaluations: grid.node_count(),
    })
}

/// Hands points to the evaluator in batches, checks its answers and counts them.
struct BatchedEvaluator<'e, 'a> {
    eval: &'e mut Evaluator<'a>,
    batch: usize,
    evaluations: usize,
}

impl BatchedEvaluator<'_, '_> {
    /// Evaluates the nodes with flat indices `nodes` and stores their values in `values`.
    fn evaluate_nodes(
        &mut self,
        grid: &GridSpec,
        nodes: &[usize],
        values: &mut [f32],
    ) -> Result<(), ExtractError> {
        let mut points = Vec::with_capacity(self.batch.min(nodes.len()));
        for chunk in nodes.chunks(self.batch) {
            points.clear();
            points.extend(chunk.iter().map(|&index| node_position(grid, index)));
            let answers = self.evaluate(&points)?;
            for (&index, value) in chunk.iter().zip(answers) {
                values[index] = value;
            }
        }
        Ok(())
    }

    fn evaluate(&mut self, points: &[Vec3]) -> Result<Vec<f32>, ExtractError> {
        let answers = (self.eval)(points);
        self.evaluations += points.len();
        if answers.len() != points.len() {
            return Err(ExtractError::EvaluatorLength {
                expected: points.len(),
                got: answers.len(),
            });
        }
        if let Some(bad) = answers.iter().position(|v| !v.is_finite()) {
            return Err(ExtractError::NonFiniteOccupancy {
                point: points[bad].to_array(),
            });
        }
        Ok(answers)
    }
}

/// Position of the node with flat (x-fastest) index `index`.
fn node_position(grid: &GridSpec, index: usize) -> Vec3 {
    let [nx, ny, _] = grid.nodes;
    grid.position(index % nx, (index / nx) % ny, index / (nx * ny))
}

/// Every node evaluated, in storage order: `(grid, values, evaluations)`.
fn dense_field(
    config: &ExtractConfig,
    eval: &mut Evaluator<'_>,
) -> Result<(GridSpec, Vec<f32>, usize), ExtractError> {
    let grid = config.grid();
    let total = grid.node_count();
    let mut evaluator = BatchedEvaluator {
        eval,
        batch: config.batch,
        evaluations: 0,
    };
    let mut values = Vec::with_capacity(total);
    let mut points = Vec::with_capacity(config.batch.min(total));
    for start in (0..total).step_by(config.batch) {
        points.clear();
        points.extend((start..(start + config.batch).min(total)).map(|i| node_position(&grid, i)));
        values.extend(evaluator.evaluate(&points)?);
    }
    Ok((grid, values, evaluator.evaluations))
}

/// The MISE field on the final grid: `(grid, values, evaluations)`. `step_done(s)` is called
/// with 0 before any work and with `s` after level `s` (1 = coarse level); an error from it
/// aborts.
fn mise_field(
    config: &ExtractConfig,
    eval: &mut Evaluator<'_>,
    step_done: &mut dyn FnMut(usize) -> Result<(), ExtractError>,
) -> Result<(GridSpec, Vec<f32>, usize), ExtractError> {
    let grid = config.grid();
    let n = config.resolution;
    let cells = n - 1;
    let mut stride = 1usize << config.refinement_levels();
    let mut evaluator = BatchedEvaluator {
        eval,
        batch: config.batch,
        evaluations: 0,
    };
    let mut values = vec![0.0f32; grid.node_count()];
    let mut evaluated = vec![false; grid.node_count()];
    step_done(0)?;

    let mut coarse_nodes = Vec::new();
    for k in (0..n).step_by(stride) {
        for j in (0..n).step_by(stride) {
            for i in (0..n).step_by(stride) {
                coarse_nodes.push(grid.index(i, j, k));
            }
        }
    }
    evaluator.evaluate_nodes(&grid, &coarse_nodes, &mut values)?;
    for &index in &coarse_nodes {
        evaluated[index] = true;
    }
    drop(coarse_nodes);
    let mut step = 1;
    step_done(step)?;

    while stride > 1 {
        let level_cells = cells / stride;
        let active = dilated(
            &cells_to_refine(&grid, &values, stride, config.iso, config.near_iso_margin),
            level_cells,
        );
        let half = stride / 2;
        let mut new_nodes = Vec::new();
        for (cell, _) in active.iter().enumerate().filter(|&(_, &a)| a) {
            let (ci, cj, ck) = (
                cell % level_cells,
                (cell / level_cells) % level_cells,
                cell / (level_cells * level_cells),
            );
            for dk in 0..3 {
                for dj in 0..3 {
                    for di in 0..3 {
                        let index = grid.index(
                            ci * stride + di * half,
                            cj * stride + dj * half,
                            ck * stride + dk * half,
                        );
                        if !evaluated[index] {
                            evaluated[index] = true;
                            new_nodes.push(index);
                        }
                    }
                }
            }
        }
        evaluator.evaluate_nodes(&grid, &new_nodes, &mut values)?;
        drop(new_nodes);
        interpolate_unevaluated(&grid, &mut values, &evaluated, stride);
        stride = half;
        step += 1;
        step_done(step)?;
    }
    Ok((grid, values, evaluator.evaluations))
}

/// Cells of the level with node spacing `stride` (in final-grid nodes) that may hold surface:
/// corners on both sides of `iso`, or all within `margin` of it. Flat x-fastest over the
/// level's `((resolution - 1) / stride)³` cells.
fn cells_to_refine(
    grid: &GridSpec,
    values: &[f32],
    stride: usize,
    iso: f32,
    margin: f32,
) -> Vec<bool> {
    use rayon::prelude::*;
    let m = (grid.nodes[0] - 1) / stride;
    let mut refine = vec![false; m * m * m];
    // One z-slab of cells per task: the result does not depend on the thread count.
    refine
        .par_chunks_mut(m * m)
        .enumerate()
        .for_each(|(ck, slab)| {
            for cj in 0..m {
                for ci in 0..m {
                    let mut inside = false;
                    let mut outside = false;
                    let mut near = true;
                    for corner in 0..8 {
                        let value = values[grid.index(
                            (ci + (corner & 1)) * stride,
                            (cj + ((corner >> 1) & 1)) * stride,
                            (ck + (corner >> 2)) * stride,
                        )];
                        if value > iso {
                            inside = true;
                        } else {
                            outside = true;
                        }
                        near &= (value - iso).abs() < margin;
                    }
                    slab[ci + m * cj] = (inside && outside) || near;
                }
            }
        });
    refine
}

/// Dilation of a flat x-fastest `m³` cell mask by one cell in all 26 directions, done as three
/// one-axis passes (a 3×3×3 box is the product of three 3-long segments).
fn dilated(mask: &[bool], m: usize) -> Vec<bool> {
    let mut current = mask.to_vec();
    for axis_step in [1, m, m * m] {
        let source = current.clone();
        for (index, out) in current.iter_mut().enumerate() {
            let coordinate = (index / axis_step) % m;
            *out = source[index]
                || (coordinate > 0 && source[index - axis_step])
                || (coordinate + 1 < m && source[index + axis_step]);
        }
    }
    current
}

/// Fills the nodes of the level with spacing `stride / 2` that were not evaluated with the
/// trilinear interpolation of the level with spacing `stride` (whose nodes are all filled).
/// A node midway along some axes is the mean of its 2, 4 or 8 coarse neighbours; a node on the
/// coarse lattice keeps its value.
fn interpolate_unevaluated(grid: &GridSpec, values: &mut [f32], evaluated: &[bool], stride: usize) {
    let n = grid.nodes[0];
    let half = stride / 2;
    // Coarse neighbours along one axis of a fine coordinate: itself, or the two either side.
    let neighbours = |c: usize| -> ([usize; 2], usize) {
        if c.is_multiple_of(stride) {
            ([c, c], 1)
        } else {
            ([c - half, c + half], 2)
        }
    };
    for k in (0..n).step_by(half) {
        let (ks, kc) = neighbours(k);
        for j in (0..n).step_by(half) {
            let (js, jc) = neighbours(j);
            for i in (0..n).step_by(half) {
                let index = grid.index(i, j, k);
                if evaluated[index] || [i, j, k].iter().all(|c| c.is_multiple_of(stride)) {
                    continue;
                }
                let (is, ic) = neighbours(i);
                let mut sum = 0.0;
                for &kk in &ks[..kc] {
                    for &jj in &js[..jc] {
                        for &ii in &is[..ic] {
                            sum += values[grid.index(ii, jj, kk)];
                        }
                    }
                }
                values[index] = sum / (ic * jc * kc) as f32;
            }
        }
    }
}

/// The components of `mesh` whose enclosed volume is at least `min_share` of the largest
/// component's, merged back into one mesh (order of the remaining triangles kept, unused
/// vertices dropped; the mesh itself, unchanged, when every component is kept).
///
/// Meant for a predicted restoration: a decoder leaves small floating specks far from the break,
/// which a printer would print as loose crumbs; 0.05 keeps every real part while dropping those.
/// Volume, not triangle count, measures a component because a thin real piece has many
/// triangles but a speck with a wrinkled surface can too. Components are compared by the absolute
/// value of their signed volume, so the inner surface of a hollow part (negative volume) is
/// weighed by the void it bounds; since a shell encloses more than its void, a kept void always
/// keeps its shell and the result stays a valid solid. `min_share` is clamped to `[0, 1]` (NaN
/// counts as 0: keep everything).
pub fn largest_components(mesh: &Mesh, min_share: f32) -> Mesh {
    let min_share = if min_share.is_nan() {
        0.0
    } else {
        f64::from(min_share.clamp(0.0, 1.0))
    };
    let (labels, count) = mesh.triangle_components();
    if count <= 1 {
        return mesh.clone();
    }
    let mut volumes = vec![0.0f64; count];
    // Signed volumes about one common point: each closed component's sum is its own volume.
    let origin = mesh.bbox().center();
    for (t, &label) in labels.iter().enumerate() {
        let [a, b, c] = mesh.triangle_corners(t).map(|v| (v - origin).as_dvec3());
        volumes[label as usize] += a.dot(b.cross(c)) / 6.0;
    }
    let largest = volumes.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let keep: Vec<bool> = volumes
        .iter()
        .map(|v| v.abs() >= min_share * largest)
        .collect();
    if keep.iter().all(|&k| k) {
        return mesh.clone();
    }
    Mesh {
        positions: mesh.positions.clone(),
        triangles: mesh
            .triangles
            .iter()
            .zip(&labels)
            .filter(|(_, label)| keep[**label as usize])
            .map(|(t, _)| *t)
            .collect(),
    }
    .compacted()
}

/// Fewest nodes along the longest side of an offset's grid: below this the level set of a
/// typical part is not resolved at all.
pub const MIN_OFFSET_RESOLUTION: usize = 8;

/// A mesh's solid with its surface moved outward by `distance` (inward when negative): the level
/// set `signed_distance = distance` of the original becomes the zero level set.
struct OffsetSolid {
    original: WindingNumber,
    distance: f32,
    bounds: Aabb,
}

impl Occupancy for OffsetSolid {
    fn contains(&self, p: Vec3) -> bool {
        self.signed_distance(p) < 0.0
    }

    fn contains_batch(&self, points: &[Vec3]) -> Vec<bool> {
        self.signed_distances(points)
            .into_iter()
            .map(|d| d < 0.0)
            .collect()
    }
}

impl Solid for OffsetSolid {
    fn signed_distance(&self, p: Vec3) -> f32 {
        self.original.signed_distance(p) - self.distance
    }

    fn signed_distances(&self, points: &[Vec3]) -> Vec<f32> {
        let mut values = Solid::signed_distances(&self.original, points);
        for value in &mut values {
            *value -= self.distance;
        }
        values
    }

    fn bounds(&self) -> Aabb {
        self.bounds
    }
}

/// The solid of a closed `mesh` offset by `distance` (model or caller units, whichever the mesh
/// is in): positive grows it, negative shrinks it, e.g. −0.2 mm of clearance so a printed
/// restoration slides into the break. `resolution` is the number of grid nodes along the longest
/// side of the offset's bounding box; the spacing it gives bounds the detail that survives.
///
/// The inside test is the winding number of `mesh` and the distance its closest-point distance,
/// so the offset surface is the exact level set (round over convex edges when growing, sharp
/// inner corners kept), re-meshed by marching cubes: welded, closed, outward. Features thinner
/// than twice a shrinking `distance` disappear, as they must. Distance 0 returns `mesh` as it is.
///
/// Errors: an invalid or empty `mesh` ([`ExtractError::InvalidMesh`]), a non-finite `distance`
/// or a `resolution` outside `MIN_OFFSET_RESOLUTION..=MAX_RESOLUTION`
/// ([`ExtractError::InvalidConfig`]), and a shrink that leaves nothing ([`ExtractError::Empty`]).
pub fn offset_solid_mesh(
    mesh: &Mesh,
    distance: f32,
    resolution: usize,
) -> Result<Mesh, ExtractError> {
    mesh.validate()?;
    if mesh.is_empty() {
        return Err(ExtractError::InvalidMesh(MeshError::Empty));
    }
    if !distance.is_finite() {
        return Err(ExtractError::InvalidConfig(
            "the offset distance must be finite",
        ));
    }
    if !(MIN_OFFSET_RESOLUTION..=MAX_RESOLUTION).contains(&resolution) {
        return Err(ExtractError::InvalidConfig(
            "the offset resolution must be between MIN_OFFSET_RESOLUTION and MAX_RESOLUTION",
        ));
    }
    if distance == 0.0 {
        return Ok(mesh.clone());
    }
    let original_bounds = mesh.bbox();
    let grown = Vec3::splat(distance.max(0.0));
    let bounds = Aabb::new(original_bounds.min - grown, original_bounds.max + grown);
    // One spare cell on each side keeps the surface off the grid's boundary, so marching cubes
    // never has to cap it there.
    let spacing = bounds.longest_side() / (resolution - 3) as f32;
    if !(spacing > 0.0 && spacing.is_finite()) {
        return Err(ExtractError::InvalidMesh(MeshError::Empty));
    }
    check_grid_memory(resolution.pow(3), memory_budget_mb())?;
    let margin = Vec3::splat(spacing);
    let grid = GridSpec::covering(bounds.min - margin, bounds.max + margin, spacing);
    let solid = OffsetSolid {
        original: WindingNumber::new(mesh),
        distance,
        bounds,
    };
    let offset = mesh_solid(&solid, &grid);
    if offset.is_empty() {
        return Err(ExtractError::Empty);
    }
    Ok(offset)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Occupancy of a solid from its signed distance: a logistic with the given width, soft
    /// like a decoder's output near the surface.
    fn occupancy(sdf: f32, width: f32) -> f32 {
        1.0 / (1.0 + (sdf / width).exp())
    }

    const WIDTH: f32 = 0.01;

    fn sphere_sdf(p: Vec3) -> f32 {
        (p - Vec3::new(0.013, -0.021, 0.007)).length() - 0.3
    }

    fn torus_sdf(p: Vec3) -> f32 {
        let q = p - Vec3::new(-0.011, 0.017, 0.004);
        let ring = (q.x * q.x + q.z * q.z).sqrt() - 0.35;
        (ring * ring + q.y * q.y).sqrt() - 0.1
    }

    /// A 0.02-thick square plate centred between two coarse (33-node) lattice planes, so no
    /// coarse node lies inside it.
    fn plate_sdf(p: Vec3) -> f32 {
        let coarse_spacing = 2.0 * MODEL_DOMAIN_HALF_EXTENT / 32.0;
        let centre = Vec3::new(0.0, 0.5 * coarse_spacing, 0.0);
        let half = Vec3::new(0.4, 0.01, 0.4);
        let d = (p - centre).abs() - half;
        d.max(Vec3::ZERO).length() + d.max_element().min(0.0)
    }

    fn evaluator(sdf: fn(Vec3) -> f32) -> impl FnMut(&[Vec3]) -> Vec<f32> {
        move |points: &[Vec3]| {
            use rayon::prelude::*;
            points
                .par_iter()
                .map(|&p| occupancy(sdf(p), WIDTH))
                .collect()
        }
    }

    fn config(resolution: usize) -> ExtractConfig {
        ExtractConfig {
            resolution,
            ..ExtractConfig::default()
        }
    }

    /// Cells whose corners straddle `iso`, as marching cubes sees them.
    fn surface_cells(grid: &GridSpec, values: &[f32], iso: f32) -> Vec<usize> {
        let m = grid.nodes[0] - 1;
        let mut out = Vec::new();
        for ck in 0..m {
            for cj in 0..m {
                for ci in 0..m {
                    let inside = (0..8)
                        .filter(|&c| {
                            values[grid.index(ci + (c & 1), cj + ((c >> 1) & 1), ck + (c >> 2))]
                                > iso
                        })
                        .count();
                    if inside != 0 && inside != 8 {
                        out.push(ci + m * (cj + m * ck));
                    }
                }
            }
        }
        out
    }

    /// The MISE field has the dense field's surface cells with the dense field's corner values,
    /// so marching cubes cannot tell them apart.
    fn assert_same_surface_field(sdf: fn(Vec3) -> f32, resolution: usize) -> (usize, usize) {
        let cfg = config(resolution);
        let (grid, dense, dense_count) = dense_field(&cfg, &mut evaluator(sdf)).unwrap();
        let (_, mise, mise_count) = mise_field(&cfg, &mut evaluator(sdf), &mut |_| Ok(())).unwrap();
        let dense_cells = surface_cells(&grid, &dense, cfg.iso);
        let mise_cells = surface_cells(&grid, &mise, cfg.iso);
        assert!(!dense_cells.is_empty());
        assert_eq!(dense_cells, mise_cells);
        let m = resolution - 1;
        for &cell in &dense_cells {
            let (ci, cj, ck) = (cell % m, (cell / m) % m, cell / (m * m));
            for c in 0..8 {
                let index = grid.index(ci + (c & 1), cj + ((c >> 1) & 1), ck + (c >> 2));
                assert_eq!(dense[index], mise[index]);
            }
        }
        (mise_count, dense_count)
    }

    /// Positions in a canonical order, so meshes can be compared whatever order they were
    /// emitted in.
    fn sorted_positions(mesh: &Mesh) -> Vec<[f32; 3]> {
        let mut positions = mesh.positions.clone();
        positions.sort_by(|a, b| {
            a.iter()
                .zip(b)
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        positions
    }

    /// MISE and dense extraction of one shape at one resolution: the same watertight mesh.
    fn compare_with_dense(name: &str, sdf: fn(Vec3) -> f32, resolution: usize) -> Extraction {
        let cfg = config(resolution);
        let dense = extract_dense(&cfg, &mut evaluator(sdf)).unwrap();
        let mut steps = Vec::new();
        let mise = extract_multires(&cfg, &mut evaluator(sdf), &mut |step, total| {
            steps.push((step, total));
            true
        })
        .unwrap();
        let levels = cfg.refinement_levels();
        let expected_steps: Vec<_> = (0..=levels + 2).map(|s| (s, levels + 2)).collect();
        assert_eq!(steps, expected_steps);
        println!(
            "{name} at {resolution}³: MISE {} evaluations, dense {} ({:.1}x fewer); {} vertices, {} triangles",
            mise.evaluations,
            dense.evaluations,
            dense.evaluations as f64 / mise.evaluations as f64,
            mise.mesh.positions.len(),
            mise.mesh.triangles.len(),
        );
        assert_eq!(dense.evaluations, resolution.pow(3));
        assert_eq!(mise.dense_evaluations, dense.evaluations);
        assert_eq!(
            mise.mesh.positions.len(),
            dense.mesh.positions.len(),
            "{name}"
        );
        assert_eq!(
            mise.mesh.triangles.len(),
            dense.mesh.triangles.len(),
            "{name}"
        );
        assert_eq!(
            sorted_positions(&mise.mesh),
            sorted_positions(&dense.mesh),
            "{name}"
        );
        assert!(mise.mesh.topology().is_watertight(), "{name}");
        assert!(dense.mesh.topology().is_watertight(), "{name}");
        mise
    }

    /// A sphere inside the cube stays clear of its boundary; one larger than the cube is closed
    /// by it and reaches the edge.
    #[test]
    fn a_surface_closed_by_the_cube_reaches_its_edge() {
        let inside =
            extract_multires(&config(65), &mut evaluator(sphere_sdf), &mut |_, _| true).unwrap();
        assert!(!reaches_domain_edge(&inside.mesh, &config(65)));
        let large = |p: Vec3| p.length() - 0.8;
        let cut = extract_multires(&config(65), &mut evaluator(large), &mut |_, _| true).unwrap();
        assert!(reaches_domain_edge(&cut.mesh, &config(65)));
    }

    #[test]
    fn multires_meshes_equal_dense_meshes() {
        let sphere_volume = 4.0 / 3.0 * std::f64::consts::PI * 0.3f64.powi(3);
        let torus_volume = 2.0 * std::f64::consts::PI.powi(2) * 0.35 * 0.1f64.powi(2);
        let plate_volume = 0.8 * 0.8 * 0.02;
        for resolution in [129, 257] {
            let sphere = compare_with_dense("sphere", sphere_sdf, resolution);
            let torus = compare_with_dense("torus", torus_sdf, resolution);
            let plate = compare_with_dense("plate", plate_sdf, resolution);
            for (mesh, exact, tolerance) in [
                (&sphere.mesh, sphere_volume, 0.01),
                (&torus.mesh, torus_volume, 0.02),
                (&plate.mesh, plate_volume, 0.05),
            ] {
                let error = mesh.volume() / exact - 1.0;
                println!("relative volume error at {resolution}³: {error:+.5}");
                assert!(
                    error.abs() < tolerance,
                    "relative volume error {error} at {resolution}"
                );
            }
            assert_eq!(sphere.mesh.component_count(), 1);
            assert_eq!(torus.mesh.component_count(), 1);
            assert_eq!(plate.mesh.component_count(), 1);
            if resolution == 257 {
                for extraction in [&sphere, &torus, &plate] {
                    assert!(extraction.evaluations * 10 <= extraction.dense_evaluations);
                }
            }
        }
    }

    #[test]
    fn the_near_iso_margin_is_what_finds_a_thin_plate() {
        // No coarse node lies in the plate, so without the margin no coarse cell straddles it.
        let cfg = ExtractConfig {
            near_iso_margin: 0.0,
            ..config(129)
        };
        let lost = extract_multires(&cfg, &mut evaluator(plate_sdf), &mut |_, _| true);
        assert_eq!(lost, Err(ExtractError::Empty));
    }

    #[test]
    fn cancellation_stops_between_levels() {
        let cfg = config(129);
        let mut counted = 0;
        let mut eval = |points: &[Vec3]| {
            counted += points.len();
            points
                .iter()
                .map(|&p| occupancy(sphere_sdf(p), WIDTH))
                .collect()
        };
        let result = extract_multires(&cfg, &mut eval, &mut |step, _| step < 2);
        assert_eq!(result, Err(ExtractError::Cancelled));
        // The coarse level and one refinement ran; the second refinement never started.
        assert!(
            counted > 33usize.pow(3) && counted < 129usize.pow(3) / 10,
            "{counted}"
        );
        let mut never =
            |_: &[Vec3]| -> Vec<f32> { unreachable!("cancelled before the first batch") };
        assert_eq!(
            extract_multires(&cfg, &mut never, &mut |_, _| false),
            Err(ExtractError::Cancelled)
        );
    }

    #[test]
    fn a_grid_beyond_the_memory_budget_is_refused_before_allocating() {
        // 1025³ nodes need about 8 GB.
        let nodes = 1025usize.pow(3);
        assert!(matches!(
            check_grid_memory(nodes, Some(1024)),
            Err(ExtractError::TooLarge { needed_mb, available_mb: 1024, .. }) if needed_mb > 8000
        ));
        assert_eq!(check_grid_memory(nodes, Some(1 << 20)), Ok(()));
        assert_eq!(check_grid_memory(nodes, None), Ok(()));
        assert_eq!(check_grid_memory(129usize.pow(3), Some(64)), Ok(()));
    }

    #[test]
    fn a_field_without_surface_is_empty() {
        let cfg = config(65);
        let mut outside = |points: &[Vec3]| vec![0.1; points.len()];
        assert_eq!(extract_dense(&cfg, &mut outside), Err(ExtractError::Empty));
        assert_eq!(
            extract_multires(&cfg, &mut outside, &mut |_, _| true),
            Err(ExtractError::Empty)
        );
    }

    /// Radius of the ball with the mesh's volume.
    fn equivalent_radius(mesh: &Mesh) -> f64 {
        (3.0 * mesh.volume() / (4.0 * std::f64::consts::PI)).cbrt()
    }

    #[test]
    fn offsets_move_a_sphere_surface_by_the_distance() {
        let sphere = Mesh::icosphere(Vec3::new(0.02, -0.01, 0.03), 0.3, 4);
        assert!((equivalent_radius(&sphere) - 0.3).abs() < 0.001);
        for (distance, radius) in [(-0.02, 0.28), (0.02, 0.32)] {
            let offset = offset_solid_mesh(&sphere, distance, 64).unwrap();
            assert!(offset.topology().is_watertight());
            assert_eq!(offset.component_count(), 1);
            let measured = equivalent_radius(&offset);
            println!("offset {distance}: equivalent radius {measured:.5} (expected {radius})");
            assert!((measured - radius).abs() < 0.002, "{measured} vs {radius}");
        }
        assert_eq!(offset_solid_mesh(&sphere, 0.0, 64).unwrap(), sphere);
        assert_eq!(
            offset_solid_mesh(&sphere, -0.35, 32),
            Err(ExtractError::Empty)
        );
        assert!(matches!(
            offset_solid_mesh(&sphere, f32::NAN, 64),
            Err(ExtractError::InvalidConfig(_))
        ));
        assert!(matches!(
            offset_solid_mesh(&sphere, 0.01, 3),
            Err(ExtractError::InvalidConfig(_))
        ));
        assert!(matches!(
            offset_solid_mesh(&Mesh::default(), 0.01, 64),
            Err(ExtractError::InvalidMesh(MeshError::Empty))
        ));
        let mut broken = sphere.clone();
        broken.triangles.push([0, 1, 1_000_000]);
        assert!(matches!(
            offset_solid_mesh(&broken, 0.01, 64),
            Err(ExtractError::InvalidMesh(MeshError::IndexOutOfRange { .. }))
        ));
    }

    #[test]
    fn refinement_levels_follow_the_grid() {
        assert_eq!(config(257).refinement_levels(), 3);
        assert_eq!(config(129).refinement_levels(), 2);
        assert_eq!(config(33).refinement_levels(), 0);
        assert_eq!(config(256).refinement_levels(), 0);
        // 96 cells = 3·2^5, but the coarse level must keep 32 cells: 96 / 2 = 48, 96 / 4 = 24.
        assert_eq!(config(97).refinement_levels(), 1);
        // Absurd settings must not overflow the shift (validation rejects them later).
        let huge = ExtractConfig {
            resolution: (1 << 62) + 1,
            coarse_resolution: 2,
            ..config(2)
        };
        assert_eq!(huge.refinement_levels(), 62);
    }

    #[test]
    fn mise_field_matches_dense_where_the_surface_is() {
        for sdf in [sphere_sdf as fn(Vec3) -> f32, torus_sdf, plate_sdf] {
            let (mise, dense) = assert_same_surface_field(sdf, 129);
            assert!(mise * 3 < dense, "{mise} vs {dense}");
        }
    }

    #[test]
    fn interpolation_reproduces_a_linear_field() {
        // A linear field is reproduced exactly by trilinear interpolation, evaluated or not.
        let cfg = ExtractConfig {
            resolution: 65,
            coarse_resolution: 9,
            ..ExtractConfig::default()
        };
        let linear = |p: Vec3| 0.5 + 0.3 * p.x - 0.2 * p.y + 0.1 * p.z;
        let mut eval = |points: &[Vec3]| points.iter().map(|&p| linear(p)).collect::<Vec<_>>();
        let (grid, values, count) = mise_field(&cfg, &mut eval, &mut |_| Ok(())).unwrap();
        assert!(count < grid.node_count());
        for (index, value) in values.iter().enumerate() {
            assert!((value - linear(node_position(&grid, index))).abs() < 1e-5);
        }
    }

    #[test]
    fn evaluator_errors_are_reported() {
        let cfg = config(33);
        let mut short = |points: &[Vec3]| vec![0.0; points.len() - 1];
        assert!(matches!(
            dense_field(&cfg, &mut short),
            Err(ExtractError::EvaluatorLength { .. })
        ));
        let mut nan = |points: &[Vec3]| vec![f32::NAN; points.len()];
        assert!(matches!(
            mise_field(&cfg, &mut nan, &mut |_| Ok(())),
            Err(ExtractError::NonFiniteOccupancy { .. })
        ));
        for bad in [
            ExtractConfig {
                resolution: 1,
                ..cfg
            },
            ExtractConfig { batch: 0, ..cfg },
            ExtractConfig {
                half_extent: f32::NAN,
                ..cfg
            },
            ExtractConfig {
                near_iso_margin: -1.0,
                ..cfg
            },
        ] {
            assert!(matches!(
                bad.validate(),
                Err(ExtractError::InvalidConfig(_))
            ));
        }
    }

    #[test]
    fn largest_components_drops_specks_and_keeps_voids() {
        let body = Mesh::icosphere(Vec3::ZERO, 0.3, 2);
        let speck = Mesh::icosphere(Vec3::new(0.5, 0.0, 0.0), 0.05, 1);
        let void = Mesh::icosphere(Vec3::ZERO, 0.2, 2).flipped();
        let mut mesh = body.clone();
        mesh.append(&speck);
        mesh.append(&void);
        // Compacting renumbers vertices, so compare what the kept parts are, not their arrays.
        let summary = |m: &Mesh| (m.triangles.len(), m.positions.len(), m.component_count());
        let kept = largest_components(&mesh, 0.05);
        let expected_volume = body.volume() + void.volume();
        let (body_triangles, body_vertices, _) = summary(&body);
        assert_eq!(summary(&kept), (2 * body_triangles, 2 * body_vertices, 2));
        assert!((kept.volume() - expected_volume).abs() < 1e-9);
        assert!(kept.topology().is_watertight());
        assert_eq!(largest_components(&mesh, 0.0), mesh);
        assert_eq!(largest_components(&mesh, f32::NAN), mesh);
        // A share above the void's (0.2³/0.3³ ≈ 0.30) keeps the shell alone.
        let shell = largest_components(&mesh, 0.5);
        assert_eq!(summary(&shell), summary(&body));
        assert!((shell.volume() - body.volume()).abs() < 1e-9);
        assert_eq!(largest_components(&Mesh::default(), 0.05), Mesh::default());
    }

    #[test]
    fn dilation_grows_by_one_cell() {
        let m = 6;
        let at = |i: usize, j: usize, k: usize| i + m * (j + m * k);
        let mut mask = vec![false; m * m * m];
        mask[at(3, 3, 3)] = true;
        mask[at(0, 0, 0)] = true;
        let grown = dilated(&mask, m);
        // A full 3×3×3 block around the inner cell, a clipped 2×2×2 one at the corner.
        assert_eq!(grown.iter().filter(|&&a| a).count(), 27 + 8);
        assert!(grown[at(1, 1, 1)] && grown[at(2, 4, 2)] && grown[at(4, 4, 4)]);
        assert!(!grown[at(5, 5, 5)] && !grown[at(2, 2, 1)]);
    }
}
