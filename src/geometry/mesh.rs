//! The triangle mesh every stage passes around, and its topology statistics.
//!
//! Positions are `f32` and triangles `u32` triples, the layout the C API hands across the boundary
//! without copying (meshoptimizer's and Manifold's convention).

use std::collections::HashMap;

use glam::Vec3;
use thiserror::Error;

use super::point_grid::PointGrid;

/// Why a mesh's arrays do not describe a valid triangle mesh.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MeshError {
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex} has a non-finite coordinate")]
    NonFiniteVertex {
        /// Index of the offending vertex.
        vertex: usize,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error(
        "triangle {triangle} refers to vertex {index}, but the mesh has {vertex_count} vertices"
    )]
    IndexOutOfRange {
        /// Index of the offending triangle.
        triangle: usize,
        /// The out-of-range vertex index.
        index: u32,
        /// Number of vertices in the mesh.
        vertex_count: usize,
    },
    /// The mesh has no triangles (or no vertices).
    #[error("the mesh is empty")]
    Empty,
}

/// Axis-aligned bounding box. An empty box has `min > max` on every axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box: including any point makes it that point.
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// Box spanning two corners.
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }

    /// Smallest box holding all `points` (empty for no points).
    pub fn from_points(points: impl IntoIterator<Item = Vec3>) -> Self {
        points.into_iter().fold(Self::EMPTY, |b, p| b.including(p))
    }

    /// This box grown to hold `p`.
    pub fn including(self, p: Vec3) -> Self {
        Self {
            min: self.min.min(p),
            max: self.max.max(p),
        }
    }

    /// Smallest box holding both boxes.
    pub fn union(self, other: Aabb) -> Self {
        Self {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// True when the box holds no point.
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// Edge lengths (zero for an empty box).
    pub fn extent(&self) -> Vec3 {
        if self.is_empty() {
            Vec3::ZERO
        } else {
            self.max - self.min
        }
    }

    /// Centre point.
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Length of the longest edge.
    pub fn longest_side(&self) -> f32 {
        self.extent().max_element()
    }

    /// Length of the diagonal.
    pub fn diagonal(&self) -> f32 {
        self.extent().length()
    }

    /// True when `p` lies inside or on the box.
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Squared distance from `p` to the box (0 inside).
    pub fn distance_squared(&self, p: Vec3) -> f32 {
        let d = (self.min - p).max(p - self.max).max(Vec3::ZERO);
        d.length_squared()
    }
}

/// Edge-based topology statistics of a mesh (after welding, if the caller welded).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct TopologyStats {
    /// Undirected edges used by exactly one triangle: holes in the surface.
    pub boundary_edges: usize,
    /// Undirected edges used by more than two triangles.
    pub non_manifold_edges: usize,
    /// Manifold edges whose two triangles traverse it in the same direction (inconsistent winding).
    pub inconsistently_oriented_edges: usize,
    /// Connected components (triangles sharing a vertex are connected).
    pub components: usize,
}

impl TopologyStats {
    /// Closed: every edge has exactly two triangles.
    pub fn is_closed(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0
    }

    /// Closed and consistently oriented: a valid solid boundary (watertight).
    pub fn is_watertight(&self) -> bool {
        self.is_closed() && self.inconsistently_oriented_edges == 0
    }
}

/// An indexed triangle mesh with `f32` positions and counter-clockwise (outward) triangles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Triangles as vertex index triples, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// A mesh from arrays, validated: finite coordinates and in-range indices.
    pub fn new(positions: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let mesh = Self {
            positions,
            triangles,
        };
        mesh.validate()?;
        Ok(mesh)
    }

    /// Checks that every coordinate is finite and every index refers to a vertex.
    /// An empty mesh is valid here; callers that need content check [`Mesh::is_empty`].
    pub fn validate(&self) -> Result<(), MeshError> {
        if let Some(vertex) = self
            .positions
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFiniteVertex { vertex });
        }
        let vertex_count = self.positions.len();
        for (triangle, tri) in self.triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= vertex_count) {
                return Err(MeshError::IndexOutOfRange {
                    triangle,
                    index,
                    vertex_count,
                });
            }
        }
        Ok(())
    }

    /// True when the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Vertex `i` as a vector.
    pub fn vertex(&self, i: u32) -> Vec3 {
        Vec3::from(self.positions[i as usize])
    }

    /// The three corners of triangle `t`.
    pub fn triangle_corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [self.vertex(a), self.vertex(b), self.vertex(c)]
    }

    /// Iterator over the corners of every triangle.
    pub fn corners(&self) -> impl Iterator<Item = [Vec3; 3]> + '_ {
        (0..self.triangles.len()).map(|t| self.triangle_corners(t))
    }

    /// Bounding box of the vertices that triangles use (all vertices if there are no triangles).
    pub fn bbox(&self) -> Aabb {
        if self.triangles.is_empty() {
            return Aabb::from_points(self.positions.iter().map(|&p| Vec3::from(p)));
        }
        Aabb::from_points(self.triangles.iter().flatten().map(|&i| self.vertex(i)))
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.corners()
            .map(|[a, b, c]| 0.5 * f64::from((b - a).cross(c - a).length()))
            .sum()
    }

    /// Enclosed volume by the divergence theorem: positive for a closed outward-oriented mesh.
    /// Accumulated in `f64` about the bounding-box centre so large offsets do not cancel digits.
    pub fn volume(&self) -> f64 {
        let o = self.bbox().center();
        self.corners()
            .map(|[a, b, c]| {
                let (a, b, c) = ((a - o).as_dvec3(), (b - o).as_dvec3(), (c - o).as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Unit normal of every triangle (zero for degenerate triangles).
    pub fn triangle_normals(&self) -> Vec<Vec3> {
        self.corners()
            .map(|[a, b, c]| (b - a).cross(c - a).normalize_or_zero())
            .collect()
    }

    /// Area-weighted vertex normals, unit length (zero for unused vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut normals = vec![Vec3::ZERO; self.positions.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let [a, b, c] = self.triangle_corners(t);
            let n = (b - a).cross(c - a);
            for &i in tri {
                normals[i as usize] += n;
            }
        }
        normals.iter().map(|n| n.normalize_or_zero()).collect()
    }

    /// Merges vertices closer than `tolerance` (exactly equal ones for `tolerance <= 0`), drops
    /// triangles that become degenerate and vertices no triangle uses.
    ///
    /// Vertices are bucketed on a grid of cell size `tolerance` and a vertex joins an earlier one
    /// in its own or a neighbouring cell when within `tolerance`, so near-duplicates straddling a
    /// cell boundary are merged too.
    pub fn welded(&self, tolerance: f32) -> Mesh {
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut positions: Vec<[f32; 3]> = Vec::new();
        if tolerance > 0.0 {
            let mut grid = PointGrid::new(tolerance);
            for (i, &p) in self.positions.iter().enumerate() {
                let v = Vec3::from(p);
                remap[i] = grid.find_within(v).unwrap_or_else(|| {
                    let j = positions.len() as u32;
                    positions.push(p);
                    grid.insert(v, j);
                    j
                });
            }
        } else {
            let mut seen: HashMap<[u32; 3], u32> = HashMap::new();
            for (i, &p) in self.positions.iter().enumerate() {
                // +0.0 and -0.0 are the same point.
                let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
                remap[i] = *seen.entry(key).or_insert_with(|| {
                    positions.push(p);
                    (positions.len() - 1) as u32
                });
            }
        }
        let triangles = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|[a, b, c]| a != b && b != c && a != c)
            .collect();
        Mesh {
            positions,
            triangles,
        }
        .compacted()
    }

    /// Drops vertices that no triangle uses, keeping the order of the rest.
    pub fn compacted(mut self) -> Mesh {
        let mut remap = vec![u32::MAX; self.positions.len()];
        let mut positions = Vec::with_capacity(self.positions.len());
        for tri in &mut self.triangles {
            for i in tri.iter_mut() {
                let slot = &mut remap[*i as usize];
                if *slot == u32::MAX {
                    *slot = positions.len() as u32;
                    positions.push(self.positions[*i as usize]);
                }
                *i = *slot;
            }
        }
        self.positions = positions;
        self
    }

    /// Edge statistics and component count. Meant for welded meshes: unwelded copies of a vertex
    /// count as distinct vertices.
    pub fn topology(&self) -> TopologyStats {
        // Directed-edge multiplicities per undirected edge: (forward uses, backward uses).
        let mut edges: HashMap<(u32, u32), (u32, u32)> =
            HashMap::with_capacity(self.triangles.len() * 2);
        for tri in &self.triangles {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                let entry = edges.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    entry.0 += 1;
                } else {
                    entry.1 += 1;
                }
            }
        }
        let mut stats = TopologyStats::default();
        for &(fwd, bwd) in edges.values() {
            match fwd + bwd {
                1 => stats.boundary_edges += 1,
                2 if fwd != 1 => stats.inconsistently_oriented_edges += 1,
                2 => {}
                _ => stats.non_manifold_edges += 1,
            }
        }
        stats.components = self.component_count();
        stats
    }

    /// Label of the connected component of every triangle (triangles sharing a vertex are
    /// connected), labels numbered 0.. in order of first appearance, and the component count.
    pub fn triangle_components(&self) -> (Vec<u32>, usize) {
        let mut parent: Vec<u32> = (0..self.positions.len() as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                parent[x as usize] = parent[parent[x as usize] as usize];
                x = parent[x as usize];
            }
            x
        }
        for &[a, b, c] in &self.triangles {
            for (u, v) in [(a, b), (b, c)] {
                let (ru, rv) = (find(&mut parent, u), find(&mut parent, v));
                if ru != rv {
                    parent[ru.max(rv) as usize] = ru.min(rv);
                }
            }
        }
        let mut label_of_root: HashMap<u32, u32> = HashMap::new();
        let labels: Vec<u32> = self
            .triangles
            .iter()
            .map(|t| {
                let root = find(&mut parent, t[0]);
                let next = label_of_root.len() as u32;
                *label_of_root.entry(root).or_insert(next)
            })
            .collect();
        (labels, label_of_root.len())
    }

    /// Number of connected components.
    pub fn component_count(&self) -> usize {
        self.triangle_components().1
    }

    /// The mesh split into its connected components, largest (by triangle count) first.
    pub fn components(&self) -> Vec<Mesh> {
        let (labels, count) = self.triangle_components();
        let mut parts = vec![Mesh::default(); count];
        for (tri, &label) in self.triangles.iter().zip(&labels) {
            parts[label as usize].triangles.push(*tri);
        }
        let mut parts: Vec<Mesh> = parts
            .into_iter()
            .map(|mut m| {
                m.positions = self.positions.clone();
                m.compacted()
            })
            .collect();
        parts.sort_by_key(|m| std::cmp::Reverse(m.triangles.len()));
        parts
    }

    /// Appends another mesh's vertices and triangles.
    pub fn append(&mut self, other: &Mesh) {
        let offset = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + offset)));
    }

    /// The mesh with every vertex mapped through `f`.
    pub fn mapped(&self, f: impl Fn(Vec3) -> Vec3) -> Mesh {
        Mesh {
            positions: self
                .positions
                .iter()
                .map(|&p| f(Vec3::from(p)).to_array())
                .collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The mesh with every triangle's orientation reversed.
    pub fn flipped(&self) -> Mesh {
        Mesh {
            positions: self.positions.clone(),
            triangles: self.triangles.iter().map(|&[a, b, c]| [a, c, b]).collect(),
        }
    }

    /// A sphere of `radius` around `centre`: an icosahedron subdivided `subdivisions` times
    /// (20·4^subdivisions outward triangles), every vertex pushed onto the sphere. A closed,
    /// welded test and benchmark mesh.
    pub fn icosphere(centre: Vec3, radius: f32, subdivisions: u32) -> Mesh {
        let t = (1.0 + 5.0f32.sqrt()) / 2.0;
        #[rustfmt::skip]
        let corners = [
            [-1.0, t, 0.0], [1.0, t, 0.0], [-1.0, -t, 0.0], [1.0, -t, 0.0],
            [0.0, -1.0, t], [0.0, 1.0, t], [0.0, -1.0, -t], [0.0, 1.0, -t],
            [t, 0.0, -1.0], [t, 0.0, 1.0], [-t, 0.0, -1.0], [-t, 0.0, 1.0],
        ];
        let mut positions: Vec<Vec3> = corners.map(|p| Vec3::from(p).normalize()).to_vec();
        #[rustfmt::skip]
        let mut triangles: Vec<[u32; 3]> = vec![
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ];
        for _ in 0..subdivisions {
            let mut midpoints: HashMap<(u32, u32), u32> = HashMap::new();
            let mut midpoint = |a: u32, b: u32, positions: &mut Vec<Vec3>| -> u32 {
                *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    positions.push((positions[a as usize] + positions[b as usize]).normalize());
                    (positions.len() - 1) as u32
                })
            };
            triangles = triangles
                .iter()
                .flat_map(|&[a, b, c]| {
                    let ab = midpoint(a, b, &mut positions);
                    let bc = midpoint(b, c, &mut positions);
                    let ca = midpoint(c, a, &mut positions);
                    [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
                })
                .collect();
        }
        Mesh {
            positions: positions
                .iter()
                .map(|&p| (centre + radius * p).to_array())
                .collect(),
            triangles,
        }
    }

    /// A torus around the z axis through the origin: ring radius `major`, tube radius `minor`,
    /// `around` × `tube` quads split into `2 · around · tube` outward triangles. A closed genus-1
    /// test and benchmark mesh.
    pub fn torus(major: f32, minor: f32, around: u32, tube: u32) -> Mesh {
        use std::f32::consts::TAU;
        let mut positions = Vec::with_capacity((around * tube) as usize);
        for i in 0..around {
            let u = i as f32 / around as f32 * TAU;
            for j in 0..tube {
                let v = j as f32 / tube as f32 * TAU;
                let ring = major + minor * v.cos();
                positions.push([ring * u.cos(), ring * u.sin(), minor * v.sin()]);
            }
        }
        let at = |i: u32, j: u32| (i % around) * tube + j % tube;
        let triangles = (0..around)
            .flat_map(|i| (0..tube).map(move |j| (i, j)))
            .flat_map(|(i, j)| {
                let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                [[a, b, c], [a, c, d]]
            })
            .collect();
        Mesh {
            positions,
            triangles,
        }
    }

    /// Flat `x, y, z, x, y, z, ...` coordinates, as the C API passes them.
    pub fn flat_positions(&self) -> &[f32] {
        self.positions.as_flattened()
    }

    /// Flat `a, b, c, a, b, c, ...` indices, as the C API passes them.
    pub fn flat_indices(&self) -> &[u32] {
        self.triangles.as_flattened()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A unit cube `[0,1]³` with 8 shared vertices and 12 outward triangles.
    pub(crate) fn unit_cube() -> Mesh {
        let positions = (0..8)
            .map(|i| [(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32])
            .collect();
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3], // z = 0
            [4, 5, 6],
            [5, 7, 6], // z = 1
            [0, 1, 4],
            [1, 5, 4], // y = 0
            [2, 6, 3],
            [3, 6, 7], // y = 1
            [0, 4, 2],
            [2, 4, 6], // x = 0
            [1, 3, 5],
            [3, 7, 5], // x = 1
        ];
        Mesh::new(positions, triangles).unwrap()
    }

    /// The cube with every triangle owning its own three vertices (as STL stores it).
    fn triangle_soup(mesh: &Mesh) -> Mesh {
        let mut soup = Mesh::default();
        for t in 0..mesh.triangles.len() {
            let base = soup.positions.len() as u32;
            soup.positions
                .extend(mesh.triangle_corners(t).map(|v| v.to_array()));
            soup.triangles.push([base, base + 1, base + 2]);
        }
        soup
    }

    #[test]
    fn cube_measures() {
        let cube = unit_cube();
        assert!((cube.area() - 6.0).abs() < 1e-9);
        assert!((cube.volume() - 1.0).abs() < 1e-9);
        assert!((cube.flipped().volume() + 1.0).abs() < 1e-9);
        let stats = cube.topology();
        assert!(stats.is_watertight(), "{stats:?}");
        assert_eq!(stats.components, 1);
        assert_eq!(cube.bbox(), Aabb::new(Vec3::ZERO, Vec3::ONE));
    }

    #[test]
    fn welding_a_soup_restores_the_cube() {
        let soup = triangle_soup(&unit_cube());
        assert_eq!(soup.positions.len(), 36);
        assert_eq!(soup.topology().boundary_edges, 36);
        let welded = soup.welded(0.0);
        assert_eq!(welded.positions.len(), 8);
        assert!(welded.topology().is_watertight());
        let mut jittered = soup.clone();
        for p in &mut jittered.positions {
            p[0] += 1e-6;
        }
        jittered.positions[0][1] -= 2e-6;
        assert_eq!(jittered.welded(1e-4).positions.len(), 8);
    }

    #[test]
    fn topology_detects_holes_flips_and_fins() {
        let mut open = unit_cube();
        open.triangles.pop();
        let s = open.topology();
        assert_eq!(s.boundary_edges, 3);
        assert!(!s.is_closed());

        let mut flipped = unit_cube();
        let [a, b, c] = flipped.triangles[0];
        flipped.triangles[0] = [a, c, b];
        let s = flipped.topology();
        assert!(s.is_closed() && !s.is_watertight());
        assert_eq!(s.inconsistently_oriented_edges, 3);

        let mut fin = unit_cube();
        fin.positions.push([0.5, 2.0, 0.5]);
        fin.triangles.push([0, 1, 8]);
        assert_eq!(fin.topology().non_manifold_edges, 1);
    }

    #[test]
    fn components_split_and_count() {
        let mut two = unit_cube();
        two.append(&unit_cube().mapped(|v| v + Vec3::new(3.0, 0.0, 0.0)));
        assert_eq!(two.component_count(), 2);
        let parts = two.components();
        assert_eq!(parts.len(), 2);
        assert!(
            parts
                .iter()
                .all(|p| p.positions.len() == 8 && p.topology().is_watertight())
        );
        assert!((two.volume() - 2.0).abs() < 1e-9);
    }

    #[test]
    fn validation_rejects_bad_arrays() {
        assert_eq!(
            Mesh::new(vec![[0.0, f32::NAN, 0.0]], vec![]),
            Err(MeshError::NonFiniteVertex { vertex: 0 })
        );
        assert!(matches!(
            Mesh::new(vec![[0.0; 3]; 2], vec![[0, 1, 2]]),
            Err(MeshError::IndexOutOfRange { index: 2, .. })
        ));
    }

    #[test]
    fn icosphere_is_a_closed_outward_sphere() {
        let sphere = Mesh::icosphere(Vec3::new(1.0, 2.0, 3.0), 0.3, 3);
        assert_eq!(sphere.triangles.len(), 20 * 64);
        assert!(sphere.topology().is_watertight());
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.3f64.powi(3);
        assert!((sphere.volume() / exact - 1.0).abs() < 0.01);
    }

    #[test]
    fn torus_is_a_closed_genus_one_surface() {
        let torus = Mesh::torus(1.0, 0.3, 48, 24);
        let stats = torus.topology();
        assert!(stats.is_watertight() && stats.components == 1);
        let euler = torus.positions.len() as i64 - (torus.triangles.len() * 3 / 2) as i64
            + torus.triangles.len() as i64;
        assert_eq!(euler, 0);
        // Positive (outward) and a little under 2π²Rr²: the inscribed polygons of 48 and 24
        // sides lose about 0.3 % and 1.1 %.
        let exact = 2.0 * std::f64::consts::PI.powi(2) * 1.0 * 0.3f64.powi(2);
        let ratio = torus.volume() / exact;
        assert!((0.975..1.0).contains(&ratio), "volume ratio {ratio}");
    }

    #[test]
    fn flat_views_match_arrays() {
        let cube = unit_cube();
        assert_eq!(cube.flat_positions().len(), 24);
        assert_eq!(cube.flat_indices()[..3], [0, 2, 1]);
    }
}
