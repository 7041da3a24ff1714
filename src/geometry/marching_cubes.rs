//! Marching cubes: values at the nodes of a [`GridSpec`] → a welded, outward-oriented triangle mesh.
//!
//! Convention: a node is **inside where its value is greater than `iso`** (the networks output
//! occupancy probabilities and are meshed at iso 0.5). NaN nodes are treated as outside, as if they
//! held exactly `iso`.
//!
//! # Why not the classic 256-case table
//! A fixed table (Lorensen's, or the 256-entry one Bourke popularised) decides every ambiguous
//! face (inside corners on one diagonal, outside on the other) from the corner pattern alone.
//! The original 15 cases extended by complement symmetry resolve a face one way for a pattern and
//! the other way for its complement, so two cubes sharing the face can disagree and leave a
//! crack; a table that always separates the same kind of corner is consistent but ignores the
//! data. This module generates its table at first use from one rule per cube face, and lets the
//! field values pick the resolution, so the two cubes of a face always cut it the same way:
//! - On each face the surface crosses the face along segments between the crossed edges. An
//!   unambiguous face has one segment; an ambiguous face has two, and whether its inside corners
//!   are joined across the face is decided by the asymptotic decider (the sign of the bilinear
//!   interpolant at the face's saddle: joined iff the product of the inside diagonal exceeds the
//!   product of the outside diagonal, values taken relative to `iso`). Both cubes compute it from
//!   the same four values, so they agree bit for bit.
//! - The segments of a cube form closed loops, each triangulated as one disc (no tunnels through a
//!   cube). Chords are chosen by a small dynamic program; a chord between two crossings on the
//!   same cube face is only allowed on the cube's high-x/y/z faces, so the two cubes of a face can
//!   never both use it (an edge with four triangles). The few loops that cannot be triangulated
//!   under that rule get one extra vertex at the mean of the loop, fanned to the loop.
//!
//! Output: one vertex per crossed grid edge (plus those loop centres), so the mesh is welded by
//! construction; triangles counter-clockwise seen from outside. A crossing is never placed closer
//! than [`EDGE_MARGIN`] of the spacing to a node, so vertices on different edges never coincide
//! and no triangle has zero area; a node whose value equals `iso` therefore lies just outside the
//! surface, consistent with the strict "inside where greater" rule.
//!
//! Work is split into fixed slabs of z-layers processed in parallel; the slab size does not depend
//! on the thread count, so the output is identical for any number of threads.

use std::sync::OnceLock;

use glam::Vec3;
use rayon::prelude::*;

use super::{GridSpec, Mesh, Solid};

/// Smallest distance, as a fraction of the grid spacing, between a surface vertex and a grid
/// node. Keeps vertices on different edges apart (no duplicates, no zero-area triangles) at a cost
/// of at most this fraction of the spacing in accuracy.
pub const EDGE_MARGIN: f32 = 1.0 / 1024.0;

/// Cube layers per parallel work item. Fixed (not derived from the thread count) so that the
/// vertex order, and with it the whole mesh, is the same for any number of threads.
const CUBE_LAYERS_PER_SLAB: usize = 8;

/// Marks a vertex index that belongs to the next slab (its top node layer is owned there).
const FOREIGN_VERTEX: u32 = 1 << 31;

/// Nodes per batch when [`mesh_solid`] evaluates a solid: large enough for batched inside tests to
/// run in parallel, small enough that node positions never need the whole grid at once.
const SOLID_BATCH_NODES: usize = 1 << 18;

/// Extracts the `iso` surface of `values` (one per grid node, x-fastest as in [`GridSpec::index`]),
/// inside where a value is greater than `iso`.
///
/// The surface is open where it meets the border of the grid; use [`marching_cubes_closed`] for a
/// watertight result. Values beyond `values.len()` (a too-short slice) count as outside, values
/// beyond the node count are ignored. A NaN `iso` gives an empty mesh.
pub fn marching_cubes(grid: &GridSpec, values: &[f32], iso: f32) -> Mesh {
    extract(grid, values, iso, Border::Open)
}

/// Like [`marching_cubes`], but everything outside the grid counts as outside, so the result is
/// always closed and consistently oriented (watertight), even where the field is inside at the
/// border. The surface there is capped just outside the border nodes.
pub fn marching_cubes_closed(grid: &GridSpec, values: &[f32], iso: f32) -> Mesh {
    extract(grid, values, iso, Border::Closed)
}

/// Meshes a solid: evaluates [`Solid::signed_distances`] at the grid nodes and extracts the zero
/// level of the negated distance with [`marching_cubes_closed`], so the result is watertight.
pub fn mesh_solid(solid: &dyn Solid, grid: &GridSpec) -> Mesh {
    let [nx, ny, nz] = grid.nodes;
    let layer = nx * ny;
    if layer == 0 || nz == 0 {
        return Mesh::default();
    }
    let layers_per_batch = SOLID_BATCH_NODES.div_ceil(layer).max(1);
    let mut values = Vec::with_capacity(grid.node_count());
    for first in (0..nz).step_by(layers_per_batch) {
        let last = (first + layers_per_batch).min(nz);
        let mut points = Vec::with_capacity((last - first) * layer);
        for k in first..last {
            for j in 0..ny {
                for i in 0..nx {
                    points.push(grid.position(i, j, k));
                }
            }
        }
        values.extend(solid.signed_distances(&points).into_iter().map(|d| -d));
    }
    marching_cubes_closed(grid, &values, 0.0)
}

/// How the grid border is treated.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Border {
    /// Cubes exist only between grid nodes: the surface stops at the border.
    Open,
    /// One layer of outside nodes surrounds the grid: the surface closes there.
    Closed,
}

/// Corner `c` of a cube sits at offset `(c & 1, c >> 1 & 1, c >> 2 & 1)` from its lowest node.
const CORNER_COUNT: usize = 8;

/// The two corners of every cube edge, lower corner first: edges 0–3 run along x, 4–7 along y,
/// 8–11 along z.
const EDGE_CORNERS: [[usize; 2]; 12] = [
    [0, 1],
    [2, 3],
    [4, 5],
    [6, 7],
    [0, 2],
    [1, 3],
    [4, 6],
    [5, 7],
    [0, 4],
    [1, 5],
    [2, 6],
    [3, 7],
];

/// The corners of every cube face, counter-clockwise seen from outside the cube. Faces 0, 2, 4
/// are the low faces (x = 0, y = 0, z = 0), faces 1, 3, 5 the high ones.
const FACE_CORNERS: [[usize; 4]; 6] = [
    [0, 4, 6, 2],
    [1, 3, 7, 5],
    [0, 1, 5, 4],
    [2, 6, 7, 3],
    [0, 2, 3, 1],
    [4, 5, 7, 6],
];

/// Faces on which a chord between two crossings may not be drawn (see the module docs).
const LOW_FACES: u8 = 0b01_0101;

/// Table entries: corner pattern (8 bits) × which ambiguous faces join their inside corners.
const TABLE_ENTRIES: usize = 256 * 64;

/// First vertex code that names a loop centre instead of a cube edge.
const CENTRE_CODE: u8 = 12;

/// Triangulations of every (corner pattern, face resolution) pair, generated once.
struct CaseTable {
    /// Bit `f` set where face `f` is ambiguous for the corner pattern.
    ambiguous_faces: [u8; 256],
    /// Entry `e` owns `triangle_codes[triangle_starts[e]..triangle_starts[e + 1]]`, three vertex
    /// codes per triangle: a cube edge (< 12) or a loop centre (`CENTRE_CODE + centre number`).
    triangle_starts: Vec<u32>,
    triangle_codes: Vec<u8>,
    /// Entry `e` owns `centre_edges[centre_starts[e]..centre_starts[e + 1]]`: for each loop centre,
    /// the bit mask of the cube edges whose crossings it averages.
    centre_starts: Vec<u32>,
    centre_edges: Vec<u16>,
}

impl CaseTable {
    fn triangles(&self, entry: usize) -> &[u8] {
        &self.triangle_codes
            [self.triangle_starts[entry] as usize..self.triangle_starts[entry + 1] as usize]
    }

    fn centres(&self, entry: usize) -> &[u16] {
        &self.centre_edges
            [self.centre_starts[entry] as usize..self.centre_starts[entry + 1] as usize]
    }
}

fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(build_case_table)
}

fn corner_inside(case: usize, corner: usize) -> bool {
    case >> corner & 1 == 1
}

fn edge_between(a: usize, b: usize) -> usize {
    EDGE_CORNERS
        .iter()
        .position(|&[p, q]| (p, q) == (a, b) || (p, q) == (b, a))
        .expect("face corners are joined by cube edges")
}

/// Faces of the cube that contain each edge, as bit masks.
fn edge_faces() -> [u8; 12] {
    let mut faces = [0u8; 12];
    for (f, q) in FACE_CORNERS.iter().enumerate() {
        for k in 0..4 {
            faces[edge_between(q[k], q[(k + 1) % 4])] |= 1 << f;
        }
    }
    faces
}

fn ambiguous_face_mask(case: usize) -> u8 {
    let mut mask = 0;
    for (f, q) in FACE_CORNERS.iter().enumerate() {
        let s = q.map(|c| corner_inside(case, c));
        if s[0] == s[2] && s[1] == s[3] && s[0] != s[1] {
            mask |= 1 << f;
        }
    }
    mask
}

/// The closed loops of crossed edges that the surface of one cube follows. Each loop runs with
/// the inside on its right seen from outside the cube, which makes its discs face outward.
fn surface_loops(case: usize, joined_faces: u8) -> Vec<Vec<u8>> {
    let mut next = [u8::MAX; 12];
    for (f, q) in FACE_CORNERS.iter().enumerate() {
        let inside = |k: usize| corner_inside(case, q[k % 4]);
        let edge_at = |k: usize| edge_between(q[k % 4], q[(k + 1) % 4]) as u8;
        // Walking the face counter-clockwise, a segment runs from an edge where we enter the
        // inside to an edge where we leave it.
        let entering: Vec<usize> = (0..4).filter(|&k| !inside(k) && inside(k + 1)).collect();
        let leaving: Vec<usize> = (0..4).filter(|&k| inside(k) && !inside(k + 1)).collect();
        match entering.len() {
            1 => next[edge_at(entering[0]) as usize] = edge_at(leaving[0]),
            2 => {
                let joined = joined_faces >> f & 1 == 1;
                for &k in &entering {
                    // Separated inside corners: leave right after the entered corner; joined:
                    // the segment instead cuts off the outside corner just before.
                    let leave = if joined { (k + 3) % 4 } else { (k + 1) % 4 };
                    next[edge_at(k) as usize] = edge_at(leave);
                }
            }
            _ => {}
        }
    }
    let mut seen = [false; 12];
    let mut loops = Vec::new();
    for start in 0..12u8 {
        if next[start as usize] == u8::MAX || seen[start as usize] {
            continue;
        }
        let mut lp = vec![start];
        seen[start as usize] = true;
        let mut e = next[start as usize];
        while e != start {
            seen[e as usize] = true;
            lp.push(e);
            e = next[e as usize];
        }
        loops.push(lp);
    }
    loops
}

/// Midpoint of a cube edge, for the chord lengths of the triangulation.
fn edge_midpoint(e: u8) -> Vec3 {
    let corner = |c: usize| Vec3::new((c & 1) as f32, (c >> 1 & 1) as f32, (c >> 2 & 1) as f32);
    let [a, b] = EDGE_CORNERS[e as usize];
    (corner(a) + corner(b)) * 0.5
}

/// Triangulates one loop as a disc of its own vertices, minimising the summed squared chord
/// length; `None` when every triangulation needs a chord that is not allowed.
fn triangulate_loop(lp: &[u8], faces_of_edge: &[u8; 12]) -> Option<Vec<[u8; 3]>> {
    let n = lp.len();
    let is_side = |i: usize, j: usize| j == i + 1 || (i == 0 && j == n - 1);
    // Chords inside a face are allowed only on high faces and only when unavoidable (they make
    // triangles that touch the face), hence the penalty.
    const IN_FACE_PENALTY: f32 = 16.0;
    let chord_cost = |i: usize, j: usize| -> Option<f32> {
        let shared = faces_of_edge[lp[i] as usize] & faces_of_edge[lp[j] as usize];
        if shared & LOW_FACES != 0 {
            return None;
        }
        let penalty = if shared != 0 { IN_FACE_PENALTY } else { 0.0 };
        Some(edge_midpoint(lp[i]).distance_squared(edge_midpoint(lp[j])) + penalty)
    };
    let mut cost = vec![vec![f32::INFINITY; n]; n];
    let mut split = vec![vec![usize::MAX; n]; n];
    for gap in 1..n {
        for i in 0..n - gap {
            let j = i + gap;
            if gap == 1 {
                cost[i][j] = 0.0;
                continue;
            }
            let own = if is_side(i, j) {
                0.0
            } else {
                match chord_cost(i, j) {
                    Some(c) => c,
                    None => continue,
                }
            };
            for k in i + 1..j {
                let c = cost[i][k] + cost[k][j] + own;
                if c < cost[i][j] {
                    cost[i][j] = c;
                    split[i][j] = k;
                }
            }
        }
    }
    if !cost[0][n - 1].is_finite() {
        return None;
    }
    let mut triangles = Vec::with_capacity(n - 2);
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j - i < 2 {
            continue;
        }
        let k = split[i][j];
        triangles.push([lp[i], lp[k], lp[j]]);
        stack.push((i, k));
        stack.push((k, j));
    }
    Some(triangles)
}

fn build_case_table() -> CaseTable {
    let faces_of_edge = edge_faces();
    let mut table = CaseTable {
        ambiguous_faces: [0; 256],
        triangle_starts: Vec::with_capacity(TABLE_ENTRIES + 1),
        triangle_codes: Vec::new(),
        centre_starts: Vec::with_capacity(TABLE_ENTRIES + 1),
        centre_edges: Vec::new(),
    };
    table.triangle_starts.push(0);
    table.centre_starts.push(0);
    for case in 0..256 {
        let ambiguous = ambiguous_face_mask(case);
        table.ambiguous_faces[case] = ambiguous;
        for joined in 0..64u8 {
            // Entries with resolution bits on unambiguous faces are never looked up.
            if joined & !ambiguous == 0 {
                let mut centres = 0u8;
                for lp in surface_loops(case, joined) {
                    match triangulate_loop(&lp, &faces_of_edge) {
                        Some(triangles) => {
                            table.triangle_codes.extend(triangles.into_iter().flatten())
                        }
                        None => {
                            let centre = CENTRE_CODE + centres;
                            centres += 1;
                            table
                                .centre_edges
                                .push(lp.iter().fold(0u16, |m, &e| m | 1 << e));
                            for k in 0..lp.len() {
                                table.triangle_codes.extend([
                                    centre,
                                    lp[k],
                                    lp[(k + 1) % lp.len()],
                                ]);
                            }
                        }
                    }
                }
            }
            table
                .triangle_starts
                .push(table.triangle_codes.len() as u32);
            table.centre_starts.push(table.centre_edges.len() as u32);
        }
    }
    table
}

/// The table entry of a cube from its corner values alone (the extraction already knows the
/// pattern from its inside bits).
#[cfg(test)]
fn cube_entry(table: &CaseTable, corners: &[f32; CORNER_COUNT], iso: f32) -> usize {
    let case = corners
        .iter()
        .enumerate()
        .fold(0, |case, (c, &v)| case | usize::from(v > iso) << c);
    resolve_entry(table, case, corners, iso)
}

/// The table entry of a cube with corner pattern `case`: the pattern and, for each ambiguous
/// face, the asymptotic decider's verdict.
fn resolve_entry(table: &CaseTable, case: usize, corners: &[f32; CORNER_COUNT], iso: f32) -> usize {
    let ambiguous = table.ambiguous_faces[case];
    let mut joined = 0;
    if ambiguous != 0 {
        for (f, q) in FACE_CORNERS.iter().enumerate() {
            if ambiguous >> f & 1 == 0 {
                continue;
            }
            let [a0, a1, a2, a3] = q.map(|c| corners[c] - iso);
            let (inside_pair, outside_pair) = if corners[q[0]] > iso {
                (a0 * a2, a1 * a3)
            } else {
                (a1 * a3, a0 * a2)
            };
            if inside_pair > outside_pair {
                joined |= 1 << f;
            }
        }
    }
    case << 6 | joined
}

/// Where along an edge from a `lower` to an `upper` node value the surface crosses, as a fraction
/// of the edge from the lower node, kept [`EDGE_MARGIN`] away from both nodes.
fn crossing_fraction(lower: f32, upper: f32, iso: f32) -> f32 {
    let lower_inside = lower > iso;
    let (inside, outside) = if lower_inside {
        (lower, upper)
    } else {
        (upper, lower)
    };
    let from_inside = (inside - iso) / (inside - outside);
    // NaN only for infinite values; the middle is as good a guess as any.
    let from_inside = if from_inside.is_nan() {
        0.5
    } else {
        from_inside.clamp(EDGE_MARGIN, 1.0 - EDGE_MARGIN)
    };
    if lower_inside {
        from_inside
    } else {
        1.0 - from_inside
    }
}

/// Maps node indices of the (possibly padded) working grid to positions.
struct Placement {
    origin: Vec3,
    spacing: f32,
    /// 1 for the closed variant, whose working grid has one padding layer before the real nodes.
    pad: f32,
}

impl Placement {
    /// Position of the crossing on the edge from working node `(i, j, k)` along `axis`.
    fn crossing(
        &self,
        node: [usize; 3],
        axis: usize,
        lower: f32,
        upper: f32,
        iso: f32,
    ) -> [f32; 3] {
        let mut p = [0.0; 3];
        for (d, out) in p.iter_mut().enumerate() {
            let mut coordinate = node[d] as f32 - self.pad;
            if d == axis {
                coordinate += crossing_fraction(lower, upper, iso);
            }
            *out = self.origin[d] + self.spacing * coordinate;
        }
        p
    }
}

/// Source of node values for one working layer, with padding and NaN handling applied.
struct Field<'a> {
    values: &'a [f32],
    nodes: [usize; 3],
    border: Border,
    iso: f32,
}

impl Field<'_> {
    /// Node counts of the working grid (the real grid plus padding on every side when closed).
    fn working_nodes(&self) -> [usize; 3] {
        match self.border {
            Border::Open => self.nodes,
            Border::Closed => self.nodes.map(|n| n + 2),
        }
    }

    /// Appends row `j` of real layer `k`: NaN and missing values become `iso` (outside).
    fn push_real_row(&self, j: usize, k: usize, out: &mut Vec<f32>) {
        let [nx, ny, _] = self.nodes;
        let start = nx * (j + ny * k);
        let available = self.values.get(start..).unwrap_or(&[]);
        let row = &available[..nx.min(available.len())];
        out.extend(row.iter().map(|&v| if v.is_nan() { self.iso } else { v }));
        out.extend(std::iter::repeat_n(self.iso, nx - row.len()));
    }

    /// Fills `out` with working layer `k`, x-fastest.
    fn fill_layer(&self, k: usize, out: &mut Vec<f32>) {
        let [wx, wy, wz] = self.working_nodes();
        out.clear();
        match self.border {
            Border::Open => {
                for j in 0..wy {
                    self.push_real_row(j, k, out);
                }
            }
            Border::Closed => {
                // The padding is "infinitely outside", so crossings next to it sit at the border
                // nodes (the margin away) and the cap hugs the grid.
                let pad = f32::NEG_INFINITY;
                if k == 0 || k == wz - 1 {
                    out.resize(wx * wy, pad);
                    return;
                }
                out.resize(wx, pad);
                for j in 1..wy - 1 {
                    out.push(pad);
                    self.push_real_row(j - 1, k - 1, out);
                    out.push(pad);
                }
                out.resize(wx * wy, pad);
            }
        }
    }
}

/// Vertex indices of the crossed edges of one node layer (x- and y-edges), indexed by the lower
/// node `i + wx * j`. Entries of uncrossed edges are stale and never read.
struct LayerVertices {
    along_x: Vec<u32>,
    along_y: Vec<u32>,
}

/// What one slab of cube layers produced: the vertices it owns and triangles whose indices are
/// local to the slab, or local to the next slab when flagged with [`FOREIGN_VERTEX`].
struct SlabMesh {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
}

struct Extraction<'a> {
    field: Field<'a>,
    placement: Placement,
    iso: f32,
    table: &'static CaseTable,
}

impl Extraction<'_> {
    /// Creates the vertices of the crossed x- and y-edges of a node layer, in a fixed order, so a
    /// slab that only references them (as foreign) numbers them exactly as their owner does.
    fn layer_vertices(
        &self,
        layer: &[f32],
        k: usize,
        map: &mut LayerVertices,
        positions: &mut Vec<[f32; 3]>,
        flag: u32,
    ) {
        let [wx, wy, _] = self.field.working_nodes();
        let iso = self.iso;
        for j in 0..wy {
            for i in 0..wx - 1 {
                let (a, b) = (layer[j * wx + i], layer[j * wx + i + 1]);
                if (a > iso) != (b > iso) {
                    map.along_x[j * wx + i] = positions.len() as u32 | flag;
                    positions.push(self.placement.crossing([i, j, k], 0, a, b, iso));
                }
            }
        }
        for j in 0..wy - 1 {
            for i in 0..wx {
                let (a, b) = (layer[j * wx + i], layer[(j + 1) * wx + i]);
                if (a > iso) != (b > iso) {
                    map.along_y[j * wx + i] = positions.len() as u32 | flag;
                    positions.push(self.placement.crossing([i, j, k], 1, a, b, iso));
                }
            }
        }
    }

    /// Creates the vertices of the crossed z-edges from node layer `k` to `k + 1`.
    fn vertical_vertices(
        &self,
        bottom: &[f32],
        top: &[f32],
        k: usize,
        map: &mut [u32],
        positions: &mut Vec<[f32; 3]>,
    ) {
        let [wx, wy, _] = self.field.working_nodes();
        let iso = self.iso;
        for j in 0..wy {
            for i in 0..wx {
                let n = j * wx + i;
                let (a, b) = (bottom[n], top[n]);
                if (a > iso) != (b > iso) {
                    map[n] = positions.len() as u32;
                    positions.push(self.placement.crossing([i, j, k], 2, a, b, iso));
                }
            }
        }
    }

    /// Triangulates cube layers `first..end` (cube layer `k` lies between node layers `k` and
    /// `k + 1`). Owns the vertices of node layers `first..end` (and `end` for the last slab) and
    /// of the z-edges between them.
    fn slab(&self, first: usize, end: usize) -> SlabMesh {
        let [wx, wy, wz] = self.field.working_nodes();
        let last_slab = end == wz - 1;
        let layer_len = wx * wy;
        let new_map = || LayerVertices {
            along_x: vec![0; layer_len],
            along_y: vec![0; layer_len],
        };
        let (mut bottom_map, mut top_map) = (new_map(), new_map());
        let mut vertical_map = vec![0u32; layer_len];
        let (mut bottom, mut top) = (Vec::with_capacity(layer_len), Vec::with_capacity(layer_len));
        let mut positions = Vec::new();
        let mut foreign_positions = Vec::new();
        let mut triangles = Vec::new();
        let (mut bottom_inside, mut top_inside) = (Vec::new(), Vec::new());
        // Corner pattern bits of two neighbouring nodes along x.
        let pair = |bits: &[u8], n: usize| bits[n] | bits[n + 1] << 1;

        self.field.fill_layer(first, &mut bottom);
        inside_bits(&bottom, self.iso, &mut bottom_inside);
        self.layer_vertices(&bottom, first, &mut bottom_map, &mut positions, 0);
        for k in first..end {
            self.field.fill_layer(k + 1, &mut top);
            self.vertical_vertices(&bottom, &top, k, &mut vertical_map, &mut positions);
            if k + 1 < end || last_slab {
                self.layer_vertices(&top, k + 1, &mut top_map, &mut positions, 0);
            } else {
                foreign_positions.clear();
                self.layer_vertices(
                    &top,
                    k + 1,
                    &mut top_map,
                    &mut foreign_positions,
                    FOREIGN_VERTEX,
                );
            }
            let maps = CubeLayerMaps {
                bottom: &bottom_map,
                top: &top_map,
                vertical: &vertical_map,
                width: wx,
            };
            inside_bits(&top, self.iso, &mut top_inside);
            for j in 0..wy - 1 {
                for i in 0..wx - 1 {
                    let n = j * wx + i;
                    let case = pair(&bottom_inside, n)
                        | pair(&bottom_inside, n + wx) << 2
                        | pair(&top_inside, n) << 4
                        | pair(&top_inside, n + wx) << 6;
                    if case == 0 || case == 255 {
                        continue;
                    }
                    let corners = [
                        bottom[n],
                        bottom[n + 1],
                        bottom[n + wx],
                        bottom[n + wx + 1],
                        top[n],
                        top[n + 1],
                        top[n + wx],
                        top[n + wx + 1],
                    ];
                    let entry = resolve_entry(self.table, usize::from(case), &corners, self.iso);
                    self.cube(
                        entry,
                        &corners,
                        [i, j, k],
                        &maps,
                        &mut positions,
                        &mut triangles,
                    );
                }
            }
            std::mem::swap(&mut bottom, &mut top);
            std::mem::swap(&mut bottom_inside, &mut top_inside);
            std::mem::swap(&mut bottom_map, &mut top_map);
        }
        SlabMesh {
            positions,
            triangles,
        }
    }

    /// Emits the triangles of one cube.
    fn cube(
        &self,
        entry: usize,
        corners: &[f32; CORNER_COUNT],
        node: [usize; 3],
        maps: &CubeLayerMaps,
        positions: &mut Vec<[f32; 3]>,
        triangles: &mut Vec<[u32; 3]>,
    ) {
        let centres: Vec<u32> = self
            .table
            .centres(entry)
            .iter()
            .map(|&mask| {
                let mut sum = Vec3::ZERO;
                for e in 0..12 {
                    if mask >> e & 1 == 1 {
                        sum += Vec3::from(self.edge_crossing(corners, node, e));
                    }
                }
                positions.push((sum / mask.count_ones() as f32).to_array());
                (positions.len() - 1) as u32
            })
            .collect();
        let vertex = |code: u8| -> u32 {
            if code >= CENTRE_CODE {
                centres[(code - CENTRE_CODE) as usize]
            } else {
                maps.edge_vertex(node[0], node[1], code)
            }
        };
        for t in self.table.triangles(entry).chunks_exact(3) {
            triangles.push([vertex(t[0]), vertex(t[1]), vertex(t[2])]);
        }
    }

    /// The crossing on cube edge `e`, computed exactly as the layer scans compute it.
    fn edge_crossing(&self, corners: &[f32; CORNER_COUNT], node: [usize; 3], e: usize) -> [f32; 3] {
        let [a, b] = EDGE_CORNERS[e];
        let lower = [
            node[0] + (a & 1),
            node[1] + (a >> 1 & 1),
            node[2] + (a >> 2 & 1),
        ];
        self.placement
            .crossing(lower, e / 4, corners[a], corners[b], self.iso)
    }
}

/// 1 where a node of the layer is inside, else 0.
fn inside_bits(layer: &[f32], iso: f32, out: &mut Vec<u8>) {
    out.clear();
    out.extend(layer.iter().map(|&v| u8::from(v > iso)));
}

/// The vertex maps around one cube layer.
struct CubeLayerMaps<'a> {
    bottom: &'a LayerVertices,
    top: &'a LayerVertices,
    vertical: &'a [u32],
    width: usize,
}

impl CubeLayerMaps<'_> {
    /// Vertex of cube edge `e` of the cube whose lowest node is `(i, j)` in this layer.
    fn edge_vertex(&self, i: usize, j: usize, e: u8) -> u32 {
        let w = self.width;
        // Within each group of four parallel edges, bit 0 and bit 1 of the edge number are the
        // offsets along the two other axes, in x, y, z order (see `EDGE_CORNERS`).
        let first = usize::from(e & 1);
        let second = usize::from(e >> 1 & 1);
        match e / 4 {
            0 => {
                let map = if second == 1 { self.top } else { self.bottom };
                map.along_x[(j + first) * w + i]
            }
            1 => {
                let map = if second == 1 { self.top } else { self.bottom };
                map.along_y[j * w + i + first]
            }
            _ => self.vertical[(j + second) * w + i + first],
        }
    }
}

fn extract(grid: &GridSpec, values: &[f32], iso: f32, border: Border) -> Mesh {
    let field = Field {
        values,
        nodes: grid.nodes,
        border,
        iso,
    };
    let working = field.working_nodes();
    if iso.is_nan() || working.iter().any(|&n| n < 2) {
        return Mesh::default();
    }
    let extraction = Extraction {
        field,
        placement: Placement {
            origin: grid.origin,
            spacing: grid.spacing,
            pad: if border == Border::Closed { 1.0 } else { 0.0 },
        },
        iso,
        table: case_table(),
    };
    let cube_layers = working[2] - 1;
    let slabs: Vec<SlabMesh> = (0..cube_layers.div_ceil(CUBE_LAYERS_PER_SLAB))
        .into_par_iter()
        .map(|s| {
            let first = s * CUBE_LAYERS_PER_SLAB;
            extraction.slab(first, (first + CUBE_LAYERS_PER_SLAB).min(cube_layers))
        })
        .collect();
    let mut offsets = Vec::with_capacity(slabs.len() + 1);
    offsets.push(0u32);
    for slab in &slabs {
        offsets.push(offsets.last().copied().unwrap_or(0) + slab.positions.len() as u32);
    }
    let triangles: Vec<Vec<[u32; 3]>> = slabs
        .par_iter()
        .enumerate()
        .map(|(s, slab)| {
            let global = |v: u32| {
                if v & FOREIGN_VERTEX != 0 {
                    offsets[s + 1] + (v & !FOREIGN_VERTEX)
                } else {
                    offsets[s] + v
                }
            };
            slab.triangles.iter().map(|t| t.map(global)).collect()
        })
        .collect();
    let mut mesh = Mesh {
        positions: Vec::with_capacity(offsets.last().copied().unwrap_or(0) as usize),
        triangles: Vec::with_capacity(triangles.iter().map(Vec::len).sum()),
    };
    for (slab, tris) in slabs.iter().zip(&triangles) {
        mesh.positions.extend_from_slice(&slab.positions);
        mesh.triangles.extend_from_slice(tris);
    }
    mesh
}

#[cfg(test)]
mod tests {
    use std::collections::{HashMap, HashSet};

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::mesh::Aabb;
    use crate::geometry::{Occupancy, Solid};

    fn sample_field(grid: &GridSpec, f: impl Fn(Vec3) -> f32) -> Vec<f32> {
        grid.positions().into_iter().map(f).collect()
    }

    /// V − E + F of a mesh whose vertices are all used.
    fn euler_characteristic(mesh: &Mesh) -> i64 {
        let mut edges = HashSet::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                edges.insert((a.min(b), a.max(b)));
            }
        }
        mesh.positions.len() as i64 - edges.len() as i64 + mesh.triangles.len() as i64
    }

    /// Everything a marching cubes mesh promises apart from closedness: every vertex used, no
    /// duplicate positions, no zero-area triangle, no edge with more than two triangles, and a
    /// single fan (disc or half-disc) of consistently oriented triangles around every vertex.
    fn assert_clean_manifold(mesh: &Mesh) {
        assert_eq!(
            mesh.clone().compacted().positions.len(),
            mesh.positions.len(),
            "unused vertices"
        );
        assert_eq!(
            mesh.welded(0.0).positions.len(),
            mesh.positions.len(),
            "duplicate vertices"
        );
        for [a, b, c] in mesh.corners() {
            assert!(
                (b - a).cross(c - a).length() > 0.0,
                "zero-area triangle {a} {b} {c}"
            );
        }
        let stats = mesh.topology();
        assert_eq!(stats.non_manifold_edges, 0, "{stats:?}");
        assert_eq!(stats.inconsistently_oriented_edges, 0, "{stats:?}");
        // Link of each vertex: the edge opposite it in each of its triangles, in orientation.
        let mut links: Vec<Vec<(u32, u32)>> = vec![Vec::new(); mesh.positions.len()];
        for &[a, b, c] in &mesh.triangles {
            links[a as usize].push((b, c));
            links[b as usize].push((c, a));
            links[c as usize].push((a, b));
        }
        for (v, link) in links.iter().enumerate() {
            let next: HashMap<u32, u32> = link.iter().copied().collect();
            assert_eq!(
                next.len(),
                link.len(),
                "vertex {v}: two triangles leave the same way"
            );
            let froms: HashSet<u32> = link.iter().map(|e| e.0).collect();
            let tos: HashSet<u32> = link.iter().map(|e| e.1).collect();
            // An open fan has exactly one start (a boundary vertex); a closed one has none.
            let starts: Vec<u32> = froms.difference(&tos).copied().collect();
            assert!(starts.len() <= 1, "vertex {v} is a pinch: {link:?}");
            let start = starts.first().copied().unwrap_or(link[0].0);
            let (mut at, mut steps) = (start, 0);
            while let Some(&to) = next.get(&at) {
                at = to;
                steps += 1;
                if at == start || steps > link.len() {
                    break;
                }
            }
            assert_eq!(steps, link.len(), "vertex {v} has a split fan: {link:?}");
        }
    }

    /// A closed surface: clean manifold, watertight, and every component a closed orientable
    /// surface (Euler characteristic even and at most 2). Returns the Euler characteristic.
    fn assert_watertight(mesh: &Mesh) -> i64 {
        assert_clean_manifold(mesh);
        let stats = mesh.topology();
        assert!(stats.is_watertight(), "{stats:?}");
        for part in mesh.components() {
            let chi = euler_characteristic(&part);
            assert!(
                chi <= 2 && chi % 2 == 0,
                "component with Euler characteristic {chi}"
            );
        }
        euler_characteristic(mesh)
    }

    fn sphere_grid(nodes: usize) -> GridSpec {
        GridSpec::cube(1.0, nodes)
    }

    #[test]
    fn sphere_is_watertight_outward_and_has_the_right_volume() {
        let radius = 0.75;
        let grid = sphere_grid(128);
        let values = sample_field(&grid, |p| radius - p.length());
        let mesh = marching_cubes(&grid, &values, 0.0);
        assert_eq!(assert_watertight(&mesh), 2);
        assert_eq!(mesh.topology().components, 1);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * f64::from(radius).powi(3);
        let volume = mesh.volume();
        assert!(volume > 0.0);
        assert!(
            (volume - exact).abs() < 0.01 * exact,
            "volume {volume} vs {exact}"
        );
        for (n, [a, b, c]) in mesh.triangle_normals().iter().zip(mesh.corners()) {
            assert!(n.dot(a + b + c) > 0.0, "inward triangle at {a}");
        }
        for p in &mesh.positions {
            let r = Vec3::from(*p).length();
            assert!(
                (r - radius).abs() < grid.spacing * 0.1,
                "vertex at radius {r}"
            );
        }
    }

    #[test]
    fn occupancy_probabilities_mesh_at_one_half() {
        let grid = sphere_grid(48);
        let values = sample_field(&grid, |p| 1.0 / (1.0 + (-(0.6 - p.length()) * 40.0).exp()));
        let mesh = marching_cubes(&grid, &values, 0.5);
        assert_eq!(assert_watertight(&mesh), 2);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.6f64.powi(3);
        assert!((mesh.volume() - exact).abs() < 0.02 * exact);
    }

    #[test]
    fn torus_has_euler_characteristic_zero() {
        let (major, minor) = (0.55f32, 0.2f32);
        let grid = sphere_grid(64);
        let values = sample_field(&grid, |p| {
            let ring = (p.x * p.x + p.y * p.y).sqrt() - major;
            minor - (ring * ring + p.z * p.z).sqrt()
        });
        for mesh in [
            marching_cubes(&grid, &values, 0.0),
            marching_cubes_closed(&grid, &values, 0.0),
        ] {
            assert_eq!(assert_watertight(&mesh), 0);
            assert_eq!(mesh.topology().components, 1);
            let exact =
                2.0 * std::f64::consts::PI.powi(2) * f64::from(major) * f64::from(minor).powi(2);
            assert!(
                (mesh.volume() - exact).abs() < 0.02 * exact,
                "{} vs {exact}",
                mesh.volume()
            );
        }
    }

    #[test]
    fn closed_variant_caps_fields_that_are_inside_at_the_border() {
        let grid = sphere_grid(40);
        // A ball larger than the grid: inside along all six faces of the box.
        let values = sample_field(&grid, |p| 1.3 - p.length());
        let open = marching_cubes(&grid, &values, 0.0);
        assert!(open.topology().boundary_edges > 0);
        assert_clean_manifold(&open);
        let closed = marching_cubes_closed(&grid, &values, 0.0);
        assert_eq!(assert_watertight(&closed), 2);
        assert_eq!(closed.topology().components, 1);
        // Everything inside: the cap is the grid's box, grown by the margin.
        let full = vec![1.0; grid.node_count()];
        assert!(marching_cubes(&grid, &full, 0.5).is_empty());
        let boxed = marching_cubes_closed(&grid, &full, 0.5);
        assert_eq!(assert_watertight(&boxed), 2);
        let side = 2.0 + 2.0 * f64::from(EDGE_MARGIN * grid.spacing);
        assert!(
            (boxed.volume() - side.powi(3)).abs() < 1e-4,
            "{}",
            boxed.volume()
        );
        let bbox = boxed.bbox();
        assert!((bbox.min + Vec3::ONE).abs().max_element() <= grid.spacing * EDGE_MARGIN * 1.01);
    }

    #[test]
    fn nan_nodes_are_outside() {
        let grid = GridSpec::cube(1.0, 9);
        let mut values = vec![1.0; grid.node_count()];
        values[grid.index(4, 4, 4)] = f32::NAN;
        let mesh = marching_cubes_closed(&grid, &values, 0.5);
        assert_eq!(assert_watertight(&mesh), 4);
        let parts = mesh.components();
        assert_eq!(parts.len(), 2);
        // The cavity around the NaN node is a closed surface facing into it.
        assert!(parts[1].volume() < 0.0);
        let open = marching_cubes(&grid, &values, 0.5);
        assert_eq!(assert_watertight(&open), 2);
        assert!(open.volume() < 0.0);
    }

    #[test]
    fn degenerate_inputs_give_empty_meshes() {
        let grid = GridSpec::cube(1.0, 8);
        assert!(marching_cubes(&grid, &[], 0.5).is_empty());
        assert!(marching_cubes_closed(&grid, &[], 0.5).is_empty());
        assert!(marching_cubes_closed(&grid, &vec![1.0; grid.node_count()], f32::NAN).is_empty());
        let flat = GridSpec {
            nodes: [5, 5, 1],
            ..grid
        };
        assert!(marching_cubes(&flat, &[1.0; 25], 0.5).is_empty());
        // A single layer still closes into a slab when the border is closed.
        assert_eq!(
            assert_watertight(&marching_cubes_closed(&flat, &[1.0; 25], 0.5)),
            2
        );
        let single = GridSpec {
            nodes: [1, 1, 1],
            ..grid
        };
        assert_eq!(
            assert_watertight(&marching_cubes_closed(&single, &[1.0], 0.5)),
            2
        );
    }

    /// Random fields of several kinds: white noise (every corner pattern and ambiguity), noise
    /// with nodes exactly at iso, noise with NaN nodes, and smooth noise with larger features.
    fn random_field(rng: &mut ChaCha8Rng, nodes: [usize; 3], kind: usize) -> Vec<f32> {
        let count = nodes.iter().product();
        match kind {
            0 => (0..count).map(|_| rng.random::<f32>()).collect(),
            1 => (0..count)
                .map(|_| [0.0, 0.5, 1.0][rng.random_range(0..3)])
                .collect(),
            2 => (0..count)
                .map(|_| {
                    if rng.random::<f32>() < 0.1 {
                        f32::NAN
                    } else {
                        rng.random()
                    }
                })
                .collect(),
            _ => {
                let coarse: Vec<f32> = (0..64).map(|_| rng.random()).collect();
                let at = |i: usize, j: usize, k: usize| coarse[i + 4 * (j + 4 * k)];
                let mut out = Vec::with_capacity(count);
                for k in 0..nodes[2] {
                    for j in 0..nodes[1] {
                        for i in 0..nodes[0] {
                            // Position in the 4³ lattice of random values, then trilinear.
                            let lattice: [f32; 3] = std::array::from_fn(|d| {
                                [i, j, k][d] as f32 / (nodes[d] - 1) as f32 * 2.999
                            });
                            let c = lattice.map(|x| x as usize);
                            let f = lattice.map(f32::fract);
                            let mut v = 0.0;
                            for corner in 0..8 {
                                let o = [corner & 1, corner >> 1 & 1, corner >> 2 & 1];
                                let w: f32 = (0..3)
                                    .map(|d| if o[d] == 1 { f[d] } else { 1.0 - f[d] })
                                    .product();
                                v += w * at(c[0] + o[0], c[1] + o[1], c[2] + o[2]);
                            }
                            out.push(v);
                        }
                    }
                }
                out
            }
        }
    }

    #[test]
    fn random_fields_never_crack() {
        let table = case_table();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut used_entries = HashSet::new();
        let mut genus_seen = 0;
        for field_index in 0..600 {
            let nodes = [0; 3].map(|_| rng.random_range(6..15usize));
            let grid = GridSpec {
                origin: Vec3::new(rng.random_range(-2.0..2.0), rng.random(), -1.0),
                spacing: rng.random_range(0.05..0.5),
                nodes,
            };
            let kind = field_index % 4;
            let values = random_field(&mut rng, nodes, kind);
            let iso = if kind == 3 {
                rng.random_range(0.3..0.7)
            } else {
                0.5
            };

            let closed = marching_cubes_closed(&grid, &values, iso);
            let chi = assert_watertight(&closed);
            assert!(chi <= 2 * closed.topology().components as i64);
            if chi < 2 * closed.topology().components as i64 {
                genus_seen += 1;
            }
            if !closed.is_empty() {
                assert!(
                    closed.volume() > 0.0,
                    "field {field_index}: volume {}",
                    closed.volume()
                );
            }

            // The open variant differs only where it meets the grid border.
            let open = marching_cubes(&grid, &values, iso);
            assert_clean_manifold(&open);
            let far = grid.position(nodes[0] - 1, nodes[1] - 1, nodes[2] - 1);
            let on_plane = |p: [f32; 3], d: usize| p[d] == grid.origin[d] || p[d] == far[d];
            let mut uses: HashMap<(u32, u32), u32> = HashMap::new();
            for t in &open.triangles {
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    *uses.entry((a.min(b), a.max(b))).or_default() += 1;
                }
            }
            for (&(a, b), &n) in &uses {
                if n == 1 {
                    let (pa, pb) = (open.positions[a as usize], open.positions[b as usize]);
                    assert!(
                        (0..3).any(|d| on_plane(pa, d) && on_plane(pb, d) && pa[d] == pb[d]),
                        "field {field_index}: crack at {pa:?}–{pb:?} inside the grid"
                    );
                }
            }

            if kind == 0 {
                for k in 0..nodes[2] - 1 {
                    for j in 0..nodes[1] - 1 {
                        for i in 0..nodes[0] - 1 {
                            let corners = std::array::from_fn(|c| {
                                values[grid.index(i + (c & 1), j + (c >> 1 & 1), k + (c >> 2 & 1))]
                            });
                            used_entries.insert(cube_entry(table, &corners, iso));
                        }
                    }
                }
            }
        }
        // White noise must have exercised every corner pattern and every realisable combination
        // of face resolutions. Of the 656 table entries, 36 (patterns 105 and 150 with certain
        // pairs of faces joined) never occurred in 20 million random cubes: the decider cannot
        // produce them, so they are unreachable rather than untested.
        let cases: HashSet<usize> = used_entries.iter().map(|e| e >> 6).collect();
        assert_eq!(cases.len(), 256);
        let valid = (0..TABLE_ENTRIES)
            .filter(|&e| (e & 63) as u8 & !table.ambiguous_faces[e >> 6] == 0)
            .count();
        assert_eq!(valid, 656);
        let with_centres = used_entries
            .iter()
            .filter(|&&e| !table.centres(e).is_empty())
            .count();
        eprintln!(
            "table entries used {} of {valid}; with loop centres {with_centres}; fields with genus {genus_seen}",
            used_entries.len()
        );
        assert_eq!(used_entries.len(), 620);
        assert!(with_centres > 0 && genus_seen > 0);
    }

    #[test]
    fn case_table_triangulates_every_loop_once() {
        let table = case_table();
        for case in 0..256 {
            for joined in 0..64u8 {
                if joined & !table.ambiguous_faces[case] != 0 {
                    continue;
                }
                let entry = case << 6 | joined as usize;
                let loops = surface_loops(case, joined);
                let crossed: usize = loops.iter().map(Vec::len).sum();
                let expected_edges = EDGE_CORNERS
                    .iter()
                    .filter(|&&[a, b]| corner_inside(case, a) != corner_inside(case, b))
                    .count();
                assert_eq!(crossed, expected_edges, "case {case}");
                // Each loop of n crossings is a disc of n − 2 triangles, or n with a centre.
                let triangles = table.triangles(entry).len() / 3;
                let centres = table.centres(entry);
                assert_eq!(
                    triangles,
                    crossed - 2 * loops.len() + 2 * centres.len(),
                    "case {case}"
                );
            }
        }
        // All-outside and all-inside cubes carry no surface.
        assert_eq!(
            table.triangles(0).len() + table.triangles(255 << 6).len(),
            0
        );
    }

    #[test]
    fn output_is_identical_for_any_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nodes = [37, 30, 45];
        let grid = GridSpec {
            origin: Vec3::splat(-1.0),
            spacing: 0.05,
            nodes,
        };
        let values = random_field(&mut rng, nodes, 3);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| marching_cubes_closed(&grid, &values, 0.5))
        };
        let one = run(1);
        assert!(!one.is_empty());
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        assert_watertight(&one);
    }

    struct Ball {
        centre: Vec3,
        radius: f32,
    }

    impl Occupancy for Ball {
        fn contains(&self, p: Vec3) -> bool {
            self.signed_distance(p) < 0.0
        }
    }

    impl Solid for Ball {
        fn signed_distance(&self, p: Vec3) -> f32 {
            p.distance(self.centre) - self.radius
        }

        fn bounds(&self) -> Aabb {
            Aabb::new(self.centre - self.radius, self.centre + self.radius)
        }
    }

    #[test]
    fn mesh_solid_meshes_the_zero_level_of_a_solid() {
        let ball = Ball {
            centre: Vec3::new(0.2, -0.1, 0.05),
            radius: 0.5,
        };
        let grid = GridSpec::covering(Vec3::splat(-0.8), Vec3::splat(0.8), 0.02);
        let mesh = mesh_solid(&ball, &grid);
        assert_eq!(assert_watertight(&mesh), 2);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.125;
        assert!((mesh.volume() - exact).abs() < 0.01 * exact);
        // Half the ball is cut off by a small grid, and the closed variant caps it.
        let cut = GridSpec::covering(Vec3::splat(-0.8), Vec3::new(0.2, 0.8, 0.8), 0.02);
        let half = mesh_solid(&ball, &cut);
        assert_eq!(assert_watertight(&half), 2);
        assert!((half.volume() - exact / 2.0).abs() < 0.02 * exact);
    }
}
