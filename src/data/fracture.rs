//! Breaking shapes: an implicit, noisy fracture tool placed across the surface of a complete solid
//! C, sized by search so that it removes a requested share of C's volume.
//!
//! Sets (METHOD.md §1, §6): the tool T is a noisy solid; R = C ∩ T is removed (the restoration),
//! B = complement of T is the break set and F = C ∩ B is the fractured part the user has. With
//! signed fields negative inside, d_F = max(d_C, −d_T) and d_R = max(d_C, d_T). Occupancy is exact
//! everywhere because T is an implicit function, not a mesh boolean.
//!
//! How a fracture is found ([`fracture`]):
//! 1. a target fraction is drawn from the configured range;
//! 2. a fixed Monte Carlo set of points inside C is drawn, and C's signed distance is evaluated at
//!    the nodes of a grid over its bounds (C is evaluated once, not per attempt);
//! 3. per attempt, a tool is placed: a jittered sphere or a box, randomly rotated, centred near a
//!    random point of C's surface, bent by a cubic warp and roughened by fractal noise;
//! 4. the tool's `offset` (which grows it where positive) is solved so the tool holds the target
//!    share of the Monte Carlo points: T's field is `value(p) − offset`, so the removed share as a
//!    function of the offset is the empirical distribution of `value` over the points, and the
//!    offset that a bisection on it converges to is the order statistic between the k-th and
//!    (k+1)-th smallest value, which is computed directly (exact, and only the tool is evaluated);
//! 5. the attempt is rejected when that offset would shrink or grow the tool beyond the configured
//!    limits (the fraction cannot be reached with this placement) or when R is not one 6-connected
//!    piece of grid nodes (every node counts: a single stray node is a second piece), and a new
//!    placement is tried with the attempt number mixed into the seed.
//!
//! The one-piece grid is by default the meshing grid itself ([`meshing_grid`] at
//! `config.resolution`), so the test sees exactly the nodes the R mesh encloses, and the accepted
//! attempt's tool values are meshed directly ([`fracture_solid`]). A coarser grid (the reference's
//! voxel check, or 64³) misses specks that the 128³ mesh then shows as extra components.
//!
//! Everything is a pure function of the seed: the same seed gives the same tool on any thread
//! count.

mod noise;
#[cfg(test)]
mod tests;

use std::ops::RangeInclusive;

use glam::{Quat, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::data::samples::{SampleError, SampleSet, generate_samples};
use crate::geometry::marching_cubes::marching_cubes_closed;
use crate::geometry::transform::NORMALIZED_LONGEST_SIDE;
use crate::geometry::winding::WindingNumber;
use crate::geometry::{Aabb, GridSpec, Mesh, Occupancy, Similarity, Solid, UpAxis};
use crate::seed::mix_seed;

pub use noise::{FractalNoise, VALUE_NOISE_GRADIENT_BOUND, value_noise};

/// Tool coordinates beyond this (in tool units, after the cubic warp's shift) no longer bend
/// further: the cubic warp's slope, and so the tool's Lipschitz bound, stays finite everywhere.
/// The tool's surface lies within about one tool unit of its centre, well inside the clamp.
pub const CUBIC_WARP_CLAMP: f32 = 2.0;

/// Points per batch when drawing the Monte Carlo volume set, so the rejection loop evaluates C in
/// parallel-friendly chunks.
const VOLUME_BATCH: usize = 8192;

/// The volume set gives up when C fills less than 1/`MAX_DRAWS_PER_POINT` of its bounds.
const MAX_DRAWS_PER_POINT: usize = 512;

/// Points per rayon task when evaluating the tool, so scheduling stays small next to the work.
const MIN_POINTS_PER_TASK: usize = 1024;

/// Bisection steps that locate a surface point between an inside and an outside point along a ray:
/// 2⁻³⁰ of the step length is far below f32 resolution at unit scale.
const SURFACE_BISECTION_STEPS: usize = 30;

/// Ray-march steps per longest side of C's bounds when looking for the first exit from C; fine
/// enough not to jump across thin walls at the connectivity grid's resolution.
const SURFACE_MARCH_STEPS_PER_SIDE: f32 = 256.0;

/// Why no fracture was produced.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FractureError {
    /// A configuration value is out of its valid range.
    #[error("invalid fracture configuration: {0}")]
    InvalidConfig(String),
    /// The complete solid's bounds are empty, infinite or flat.
    #[error("the complete solid has unusable bounds {min:?}..{max:?}")]
    InvalidBounds {
        /// Smallest corner of the reported bounds.
        min: [f32; 3],
        /// Largest corner of the reported bounds.
        max: [f32; 3],
    },
    /// Too few random points in the bounds fell inside the complete solid.
    #[error(
        "the complete solid is empty or too thin: {found} of {drawn} points in its bounds were inside"
    )]
    EmptySolid {
        /// Points drawn uniformly in the bounds.
        drawn: usize,
        /// How many of them were inside.
        found: usize,
    },
    /// Every attempt was rejected.
    #[error(
        "no valid fracture in {attempts} attempts ({disconnected} with a restoration in several pieces, \
         {unreachable} where the removed fraction could not be reached)"
    )]
    NoValidFracture {
        /// Attempts made.
        attempts: u32,
        /// Attempts rejected because R was not one connected piece.
        disconnected: u32,
        /// Attempts rejected because the target fraction needed a tool outside the size limits.
        unreachable: u32,
    },
    /// The input mesh cannot be normalised (no triangles, or all vertices at one point).
    #[error("the mesh is empty or has no extent")]
    DegenerateMesh,
    /// Meshing produced an empty part (too small for the resolution), so it cannot be sampled
    /// or, for F, normalised.
    #[error("the {part} mesh came out empty at resolution {resolution}")]
    EmptyPartMesh {
        /// Which part.
        part: &'static str,
        /// The meshing resolution.
        resolution: usize,
    },
    /// Labelling the samples failed.
    #[error("sampling the fracture failed: {0}")]
    Samples(String),
}

impl From<SampleError> for FractureError {
    fn from(e: SampleError) -> Self {
        FractureError::Samples(e.to_string())
    }
}

/// Parameters of fracturing. Lengths are relative to the longest side of the complete solid's
/// bounding box (1 for a normalised "unit" shape), so the same configuration breaks a normalised
/// shape and a shape in millimetres alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FractureConfig {
    /// Range of the removed volume fraction vol(R) / vol(C); a target is drawn uniformly from it.
    pub removed: RangeInclusive<f32>,
    /// Marching-cubes nodes along the longest side of C's bounds when meshing C, F and R.
    pub resolution: usize,
    /// Grid nodes along the longest side of C's bounds for the one-piece test of R; `None` (the
    /// default) means `resolution`: the test then runs on the meshing grid's own nodes (one piece
    /// of nodes is one R mesh), shares C's evaluation with the meshing, and the accepted tool's
    /// values are meshed directly.
    pub connectivity_resolution: Option<usize>,
    /// Tool placements tried before giving up.
    pub max_attempts: u32,
    /// Monte Carlo points inside C on which the removed fraction is measured.
    pub volume_points: usize,
    /// Labelled samples generated per fractured shape.
    pub samples: usize,
    /// Range of the tool's base size (sphere radius, box scale), relative to C's longest side.
    pub tool_size: RangeInclusive<f32>,
    /// Probability that the tool is a box rather than a jittered sphere.
    pub box_probability: f32,
    /// Each radius of the sphere tool is scaled by a factor drawn from `1 ± sphere_jitter`.
    pub sphere_jitter: f32,
    /// Range of each half extent of the box tool, in tool units (multiples of the base size).
    pub box_half_extent: RangeInclusive<f32>,
    /// The tool's centre is moved off the surface point by up to this many tool units.
    pub centre_jitter: f32,
    /// Range of the noise amplitude on the tool's field, relative to C's longest side.
    pub noise_amplitude: RangeInclusive<f32>,
    /// Noise lattice cells per tool unit at the first octave.
    pub noise_frequency: f32,
    /// Noise octaves.
    pub noise_octaves: u32,
    /// Range of the cubic warp coefficient k in `v += k·(v + e)³` (tool units).
    pub cubic_warp: RangeInclusive<f32>,
    /// Length of the cubic warp's random shift e in tool units: an off-centre warp bends the break
    /// surface instead of squaring the tool symmetrically (the reference warps a tool shifted 0.8).
    pub cubic_shift: f32,
    /// The offset may grow the tool by at most this many tool units.
    pub max_growth: f32,
    /// The offset may shrink the tool by at most this many tool units.
    pub max_shrink: f32,
    /// F's longest side in the model frame the samples are labelled in
    /// ([`NORMALIZED_LONGEST_SIDE`] by default; smaller for models of large breaks, whose
    /// missing part reaches far past F's box). A model must be restored in the frame it was
    /// trained in: the model file records it (`model::file::normalisation_name`).
    pub frame_side: f32,
}

impl FractureConfig {
    /// Dataset 1 of the paper: 5–20 % of the volume removed.
    pub const DATASET_1: FractureConfig = FractureConfig {
        removed: 0.05..=0.20,
        resolution: 128,
        connectivity_resolution: None,
        max_attempts: 64,
        volume_points: 65_536,
        samples: 100_000,
        tool_size: 0.4..=0.6,
        box_probability: 0.3,
        sphere_jitter: 0.15,
        box_half_extent: 0.6..=1.0,
        centre_jitter: 0.15,
        noise_amplitude: 0.02..=0.08,
        noise_frequency: 1.5,
        noise_octaves: 3,
        cubic_warp: 0.0..=0.25,
        cubic_shift: 0.8,
        max_growth: 1.5,
        max_shrink: 0.8,
        frame_side: NORMALIZED_LONGEST_SIDE,
    };

    /// Dataset 2 of the paper: 45–55 % of the volume removed.
    pub const DATASET_2: FractureConfig = FractureConfig {
        removed: 0.45..=0.55,
        ..Self::DATASET_1
    };

    /// Nodes along C's longest side of the one-piece test's grid.
    pub fn connectivity_resolution(&self) -> usize {
        self.connectivity_resolution.unwrap_or(self.resolution)
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), FractureError> {
        let bad = |what: String| Err(FractureError::InvalidConfig(what));
        let ordered = |r: &RangeInclusive<f32>| {
            r.start().is_finite() && r.end().is_finite() && r.start() <= r.end()
        };
        let (lo, hi) = (*self.removed.start(), *self.removed.end());
        if !(ordered(&self.removed) && lo > 0.0 && hi < 1.0) {
            return bad(format!(
                "removed must satisfy 0 < min <= max < 1, got {lo}..={hi}"
            ));
        }
        if self.resolution < 8 {
            return bad(format!(
                "resolution must be at least 8, got {}",
                self.resolution
            ));
        }
        if self.connectivity_resolution() < 8 {
            return bad(format!(
                "connectivity_resolution must be at least 8, got {}",
                self.connectivity_resolution()
            ));
        }
        if self.max_attempts == 0 {
            return bad("max_attempts must be at least 1".into());
        }
        if !Similarity::is_frame_side(self.frame_side) {
            return bad(format!(
                "frame_side must be in (0, {NORMALIZED_LONGEST_SIDE}], got {}",
                self.frame_side
            ));
        }
        // The fraction is resolved to 1/volume_points; fewer points cannot hit a 5 % target well.
        if self.volume_points < 1000 {
            return bad(format!(
                "volume_points must be at least 1000, got {}",
                self.volume_points
            ));
        }
        for (name, range, min) in [
            ("tool_size", &self.tool_size, f32::MIN_POSITIVE),
            ("box_half_extent", &self.box_half_extent, f32::MIN_POSITIVE),
            ("noise_amplitude", &self.noise_amplitude, 0.0),
            ("cubic_warp", &self.cubic_warp, 0.0),
        ] {
            if !(ordered(range) && *range.start() >= min) {
                return bad(format!(
                    "{name} must be an ordered range of values >= {min}"
                ));
            }
        }
        for (name, value, max) in [
            ("box_probability", self.box_probability, 1.0),
            ("sphere_jitter", self.sphere_jitter, 0.9),
            ("centre_jitter", self.centre_jitter, f32::MAX),
            ("noise_frequency", self.noise_frequency, f32::MAX),
            ("cubic_shift", self.cubic_shift, CUBIC_WARP_CLAMP),
            ("max_growth", self.max_growth, f32::MAX),
            ("max_shrink", self.max_shrink, f32::MAX),
        ] {
            if !(value.is_finite() && (0.0..=max).contains(&value)) {
                return bad(format!("{name} must lie in [0, {max}], got {value}"));
            }
        }
        if !(1..=8).contains(&self.noise_octaves) {
            return bad(format!(
                "noise_octaves must lie in 1..=8, got {}",
                self.noise_octaves
            ));
        }
        Ok(())
    }
}

impl Default for FractureConfig {
    /// [`FractureConfig::DATASET_1`].
    fn default() -> Self {
        Self::DATASET_1
    }
}

/// The primitive the tool starts from, in tool units (one unit is the tool's base size).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ToolShape {
    /// An ellipsoid with radii near 1: a sphere with a per-axis jitter.
    JitteredSphere {
        /// Semi-axes along the tool's local x, y, z.
        radii: [f32; 3],
    },
    /// A box.
    Box {
        /// Half edge lengths along the tool's local x, y, z.
        half_extents: [f32; 3],
    },
}

impl ToolShape {
    /// A 1-Lipschitz field negative inside the primitive and zero on its surface (exact for the
    /// box, a lower bound of the distance for the ellipsoid).
    fn field(&self, w: Vec3) -> f32 {
        match *self {
            ToolShape::JitteredSphere { radii } => {
                // |∇|w/r|| <= 1/min r, so scaling by min r makes the field 1-Lipschitz.
                let r = Vec3::from(radii);
                r.min_element() * ((w / r).length() - 1.0)
            }
            ToolShape::Box { half_extents } => {
                let q = w.abs() - Vec3::from(half_extents);
                q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
            }
        }
    }

    /// Radius (tool units) of a ball around the origin holding every `w` whose field is below `g`.
    fn reach(&self, g: f32) -> f32 {
        match *self {
            ToolShape::JitteredSphere { radii } => {
                let r = Vec3::from(radii);
                (r.max_element() * (1.0 + g / r.min_element())).max(0.0)
            }
            ToolShape::Box { half_extents } => {
                // The box field is at least max_i(|w_i| − h_i), so |w_i| < h_i + g.
                (Vec3::from(half_extents) + Vec3::splat(g))
                    .max(Vec3::ZERO)
                    .length()
            }
        }
    }
}

/// The fracture tool T: a noisy solid placed across C's surface.
///
/// In tool coordinates `u = Rᵀ(p − centre) / size` the field is
/// `size · shape(u + k·clamp(u + e)³) + A · noise(u) − offset`, negative inside. The cubic warp
/// is monotone per axis with slope at least 1, so the tool stays one bounded solid; the field's
/// Lipschitz constant is bounded by [`FractureTool::lipschitz_bound`], and the signed distance is
/// the field divided by it, a lower bound of the Euclidean distance with the exact sign.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FractureTool {
    /// The primitive, in tool units.
    pub shape: ToolShape,
    /// Centre of the tool in the frame of the complete solid.
    pub centre: [f32; 3],
    /// Unit quaternion `[x, y, z, w]` rotating tool axes into the solid's frame.
    pub rotation: [f32; 4],
    /// Length of one tool unit in the solid's frame (the base size).
    pub size: f32,
    /// Cubic warp coefficient k.
    pub cubic_warp: f32,
    /// Cubic warp shift e, tool units.
    pub cubic_shift: [f32; 3],
    /// Amplitude A of the noise added to the field, in the solid's units.
    pub noise_amplitude: f32,
    /// The noise, over tool coordinates.
    pub noise: FractalNoise,
    /// Subtracted from the field: positive grows the tool, negative shrinks it (solid's units).
    pub offset: f32,
}

impl FractureTool {
    /// The field without the offset, so `contains(p)` is `value(p) < offset`. Every evaluation of
    /// the tool goes through this one function, so the offset search and the final labels agree.
    fn offsetless_value(&self, p: Vec3) -> f32 {
        let u = self.tool_coordinates(p);
        let shifted = (u + Vec3::from(self.cubic_shift)).clamp(
            Vec3::splat(-CUBIC_WARP_CLAMP),
            Vec3::splat(CUBIC_WARP_CLAMP),
        );
        let w = u + self.cubic_warp * shifted * shifted * shifted;
        self.size * self.shape.field(w) + self.noise_amplitude * self.noise.sample(u)
    }

    /// Solid frame → tool coordinates.
    fn tool_coordinates(&self, p: Vec3) -> Vec3 {
        let rotation = Quat::from_array(self.rotation);
        rotation.conjugate() * (p - Vec3::from(self.centre)) / self.size
    }

    /// The raw field `value − offset` (not divided by the Lipschitz bound).
    pub fn field(&self, p: Vec3) -> f32 {
        self.offsetless_value(p) - self.offset
    }

    /// The same tool with another offset.
    pub fn with_offset(&self, offset: f32) -> Self {
        Self { offset, ..*self }
    }

    /// A bound on the gradient norm of [`FractureTool::field`] (solid units per solid unit):
    /// the primitive is 1-Lipschitz, the warp's Jacobian has norm at most `1 + 3k·clamp²`, and
    /// the noise adds `A · noise slope / size`.
    pub fn lipschitz_bound(&self) -> f32 {
        1.0 + 3.0 * self.cubic_warp * CUBIC_WARP_CLAMP * CUBIC_WARP_CLAMP
            + self.noise_amplitude * self.noise.gradient_bound() / self.size
    }

    /// Field values without the offset at many points (parallel, order kept).
    fn offsetless_values(&self, points: &[Vec3]) -> Vec<f32> {
        points
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&p| self.offsetless_value(p))
            .collect()
    }
}

impl Occupancy for FractureTool {
    fn contains(&self, p: Vec3) -> bool {
        // Through the signed distance, so the sign of `signed_distance` and `contains` can never
        // disagree (not even where a tiny negative field would underflow to −0 in the division).
        self.signed_distance(p) < 0.0
    }

    fn contains_batch(&self, points: &[Vec3]) -> Vec<bool> {
        self.signed_distances(points)
            .into_iter()
            .map(|d| d < 0.0)
            .collect()
    }
}

impl Solid for FractureTool {
    fn signed_distance(&self, p: Vec3) -> f32 {
        self.field(p) / self.lipschitz_bound()
    }

    fn signed_distances(&self, points: &[Vec3]) -> Vec<f32> {
        let lipschitz = self.lipschitz_bound();
        points
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&p| (self.offsetless_value(p) - self.offset) / lipschitz)
            .collect()
    }

    fn bounds(&self) -> Aabb {
        // Inside, size·shape(w) < offset + A (noise >= −1), so w lies within `reach` of the
        // origin. Per axis the warp w = φ(u) has slope >= 1, so u lies within |w| of the root u0
        // of φ, and |u0| <= |φ(0)| = k·|clamp(e)|³.
        let g = (self.offset + self.noise_amplitude) / self.size;
        let e = Vec3::from(self.cubic_shift).clamp(
            Vec3::splat(-CUBIC_WARP_CLAMP),
            Vec3::splat(CUBIC_WARP_CLAMP),
        );
        let root = (self.cubic_warp * e * e * e).length();
        let radius = self.size * (self.shape.reach(g) + root);
        let centre = Vec3::from(self.centre);
        Aabb::new(centre - Vec3::splat(radius), centre + Vec3::splat(radius))
    }
}

/// Which set of a fracture a [`FracturePart`] stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum PartKind {
    /// F = C ∩ B, what the user has: d_F = max(d_C, −d_T).
    Fractured,
    /// R = C ∩ T, the removed restoration: d_R = max(d_C, d_T).
    Restoration,
    /// B = complement of T: d_B = −d_T. Unbounded; see [`FracturePart`]'s `bounds`.
    BreakSet,
}

/// The solid of F, R or B for a complete solid C and a tool.
///
/// Occupancy is exact (`contains` combines C's and T's inside tests); the signed distance is the
/// max/min combination of the two fields, a distance bound when both are. Only on T's surface
/// itself (field exactly zero) may `contains` of F say inside while d_F is 0.
/// `bounds` is C's box for F, C's box cut to T's for R, and for the unbounded B the box of C and T
/// together (outside it B holds everything and nothing there differs between F and C).
#[derive(Clone, Copy)]
pub struct FracturePart<'a> {
    /// The complete solid C.
    pub complete: &'a dyn Solid,
    /// The tool T.
    pub tool: &'a FractureTool,
    /// Which set this is.
    pub kind: PartKind,
}

impl std::fmt::Debug for FracturePart<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FracturePart")
            .field("tool", self.tool)
            .field("kind", &self.kind)
            .finish_non_exhaustive()
    }
}

impl FracturePart<'_> {
    fn combine_inside(&self, in_complete: bool, in_tool: bool) -> bool {
        match self.kind {
            PartKind::Fractured => in_complete && !in_tool,
            PartKind::Restoration => in_complete && in_tool,
            PartKind::BreakSet => !in_tool,
        }
    }

    fn combine_distance(&self, complete: f32, tool: f32) -> f32 {
        match self.kind {
            PartKind::Fractured => complete.max(-tool),
            PartKind::Restoration => complete.max(tool),
            PartKind::BreakSet => -tool,
        }
    }
}

impl Occupancy for FracturePart<'_> {
    fn contains(&self, p: Vec3) -> bool {
        let in_tool = self.tool.contains(p);
        match self.kind {
            PartKind::BreakSet => !in_tool,
            _ => self.combine_inside(self.complete.contains(p), in_tool),
        }
    }

    fn contains_batch(&self, points: &[Vec3]) -> Vec<bool> {
        let in_tool = self.tool.contains_batch(points);
        if self.kind == PartKind::BreakSet {
            return in_tool.into_iter().map(|t| !t).collect();
        }
        let in_complete = self.complete.contains_batch(points);
        in_complete
            .into_iter()
            .zip(in_tool)
            .map(|(c, t)| self.combine_inside(c, t))
            .collect()
    }
}

impl Solid for FracturePart<'_> {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let tool = self.tool.signed_distance(p);
        match self.kind {
            PartKind::BreakSet => -tool,
            _ => self.combine_distance(self.complete.signed_distance(p), tool),
        }
    }

    fn signed_distances(&self, points: &[Vec3]) -> Vec<f32> {
        let tool = self.tool.signed_distances(points);
        if self.kind == PartKind::BreakSet {
            return tool.into_iter().map(|t| -t).collect();
        }
        let complete = self.complete.signed_distances(points);
        complete
            .into_iter()
            .zip(tool)
            .map(|(c, t)| self.combine_distance(c, t))
            .collect()
    }

    fn bounds(&self) -> Aabb {
        let complete = self.complete.bounds();
        let tool = self.tool.bounds();
        match self.kind {
            PartKind::Fractured => complete,
            PartKind::Restoration => {
                let cut = Aabb::new(complete.min.max(tool.min), complete.max.min(tool.max));
                if cut.is_empty() { Aabb::EMPTY } else { cut }
            }
            PartKind::BreakSet => complete.union(tool),
        }
    }
}

/// A fracture of one complete solid: the tool and what it removed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fracture {
    /// The tool, offset included: R = C ∩ T.
    pub tool: FractureTool,
    /// vol(R) / vol(C) measured with the final tool on the Monte Carlo volume set.
    pub removed_fraction: f64,
    /// The fraction drawn from the configured range.
    pub target_fraction: f64,
    /// Tool placements tried, the accepted one included.
    pub attempts: u32,
    /// The seed the fracture was made from.
    pub seed: u64,
    /// Monte Carlo points the fraction was measured on (its resolution is 1 / this).
    pub volume_points: usize,
}

impl Fracture {
    /// The fractured part F = C ∩ B of `complete`.
    pub fn fractured_part<'a>(&'a self, complete: &'a dyn Solid) -> FracturePart<'a> {
        self.part(complete, PartKind::Fractured)
    }

    /// The restoration R = C ∩ T of `complete`.
    pub fn restoration_part<'a>(&'a self, complete: &'a dyn Solid) -> FracturePart<'a> {
        self.part(complete, PartKind::Restoration)
    }

    /// The break set B = complement of T (`complete` only sets its reported bounds).
    pub fn break_set<'a>(&'a self, complete: &'a dyn Solid) -> FracturePart<'a> {
        self.part(complete, PartKind::BreakSet)
    }

    /// The part of `kind`.
    pub fn part<'a>(&'a self, complete: &'a dyn Solid, kind: PartKind) -> FracturePart<'a> {
        FracturePart {
            complete,
            tool: &self.tool,
            kind,
        }
    }
}

/// A uniform draw from a closed range (its start when it is a single value).
fn draw(rng: &mut ChaCha8Rng, range: &RangeInclusive<f32>) -> f32 {
    if range.start() >= range.end() {
        *range.start()
    } else {
        rng.random_range(range.clone())
    }
}

/// A uniformly distributed unit vector.
fn random_unit(rng: &mut ChaCha8Rng) -> Vec3 {
    loop {
        let v = Vec3::new(
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        );
        let length = v.length();
        if length > 1e-6 {
            return v / length;
        }
    }
}

/// A uniformly distributed rotation (Shoemake's method).
fn random_rotation(rng: &mut ChaCha8Rng) -> Quat {
    let (u1, u2, u3) = (
        rng.random::<f32>(),
        rng.random::<f32>(),
        rng.random::<f32>(),
    );
    let tau = std::f32::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    Quat::from_xyzw(
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    )
    .normalize()
}

/// True when the bounds can carry a fracture: finite, non-empty and with a positive longest side.
fn usable(bounds: &Aabb) -> bool {
    !bounds.is_empty()
        && bounds.min.is_finite()
        && bounds.max.is_finite()
        && bounds.longest_side() > 0.0
}

/// Points drawn uniformly in C's bounds that fell inside C: the fixed set on which every
/// attempt's removed fraction is measured, so C is evaluated only once per fracture.
fn inside_points(
    complete: &dyn Solid,
    bounds: &Aabb,
    count: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Vec3>, FractureError> {
    let mut inside = Vec::with_capacity(count);
    let mut drawn = 0;
    let max_draws = count.saturating_mul(MAX_DRAWS_PER_POINT);
    let extent = bounds.extent();
    while inside.len() < count && drawn < max_draws {
        let batch: Vec<Vec3> = (0..VOLUME_BATCH)
            .map(|_| bounds.min + extent * Vec3::new(rng.random(), rng.random(), rng.random()))
            .collect();
        drawn += batch.len();
        let flags = complete.contains_batch(&batch);
        inside.extend(
            batch
                .into_iter()
                .zip(flags)
                .filter_map(|(p, f)| f.then_some(p)),
        );
    }
    if inside.len() < count {
        return Err(FractureError::EmptySolid {
            drawn,
            found: inside.len(),
        });
    }
    inside.truncate(count);
    Ok(inside)
}

/// The first point where the ray from `start` (inside C) along `direction` leaves C, to within
/// f32 precision. Beyond C's bounds everything is outside, so the march always ends.
fn surface_point(complete: &dyn Solid, bounds: &Aabb, start: Vec3, direction: Vec3) -> Vec3 {
    let step = bounds.longest_side() / SURFACE_MARCH_STEPS_PER_SIDE;
    let max_steps = (bounds.diagonal() / step).ceil() as usize + 1;
    let mut inside_t = 0.0;
    let mut outside_t = None;
    for i in 1..=max_steps {
        let t = step * i as f32;
        let p = start + direction * t;
        if !bounds.contains(p) || !complete.contains(p) {
            outside_t = Some(t);
            break;
        }
        inside_t = t;
    }
    let mut outside_t = outside_t.unwrap_or(step * (max_steps + 1) as f32);
    for _ in 0..SURFACE_BISECTION_STEPS {
        let mid = 0.5 * (inside_t + outside_t);
        let p = start + direction * mid;
        if bounds.contains(p) && complete.contains(p) {
            inside_t = mid;
        } else {
            outside_t = mid;
        }
    }
    start + direction * (0.5 * (inside_t + outside_t))
}

/// Places a tool with zero offset: shape, size, rotation, centre near a random surface point of C,
/// warp and noise, all drawn from `rng`.
fn place_tool(
    complete: &dyn Solid,
    bounds: &Aabb,
    inside: &[Vec3],
    config: &FractureConfig,
    rng: &mut ChaCha8Rng,
) -> FractureTool {
    let unit = bounds.longest_side();
    let size = draw(rng, &config.tool_size) * unit;
    let shape = if rng.random::<f32>() < config.box_probability {
        ToolShape::Box {
            half_extents: std::array::from_fn(|_| draw(rng, &config.box_half_extent)),
        }
    } else {
        let jitter = config.sphere_jitter;
        ToolShape::JitteredSphere {
            radii: std::array::from_fn(|_| draw(rng, &((1.0 - jitter)..=(1.0 + jitter)))),
        }
    };
    let rotation = random_rotation(rng);
    let start = inside[rng.random_range(0..inside.len())];
    let direction = random_unit(rng);
    let surface = surface_point(complete, bounds, start, direction);
    // Uniform in a ball of radius centre_jitter tool units.
    let jitter = random_unit(rng) * config.centre_jitter * size * rng.random::<f32>().cbrt();
    let cubic_warp = draw(rng, &config.cubic_warp);
    let cubic_shift = random_unit(rng) * config.cubic_shift;
    let noise_amplitude = draw(rng, &config.noise_amplitude) * unit;
    let noise = FractalNoise {
        octaves: config.noise_octaves,
        ..FractalNoise::new(rng.random(), config.noise_frequency)
    };
    FractureTool {
        shape,
        centre: (surface + jitter).to_array(),
        rotation: rotation.to_array(),
        size,
        cubic_warp,
        cubic_shift: cubic_shift.to_array(),
        noise_amplitude,
        noise,
        offset: 0.0,
    }
}

/// The offset at which exactly `k` of the offsetless `values` lie below it: halfway between the
/// k-th and (k+1)-th smallest. `None` when ties make `k` unreachable.
fn offset_for_count(values: &[f32], k: usize) -> Option<f32> {
    if k == 0 || k >= values.len() {
        return None;
    }
    let mut sorted = values.to_vec();
    let (_, &mut above, _) = sorted.select_nth_unstable_by(k, f32::total_cmp);
    let below = sorted[..k]
        .iter()
        .copied()
        .max_by(f32::total_cmp)
        .unwrap_or(f32::NEG_INFINITY);
    (below < above).then_some(below + 0.5 * (above - below))
}

/// The smallest k with k/n >= lo and the largest with k/n <= hi, in exact f64 comparisons, and
/// the k nearest to `target` between them (`None` when no k/n lies in the range).
fn count_for_fraction(target: f64, lo: f64, hi: f64, n: usize) -> Option<usize> {
    let nf = n as f64;
    let mut k_lo = (lo * nf).ceil() as usize;
    while k_lo > 0 && (k_lo - 1) as f64 / nf >= lo {
        k_lo -= 1;
    }
    while (k_lo as f64 / nf) < lo {
        k_lo += 1;
    }
    let mut k_hi = ((hi * nf).floor() as usize).min(n);
    while k_hi < n && (k_hi + 1) as f64 / nf <= hi {
        k_hi += 1;
    }
    while k_hi > 0 && (k_hi as f64 / nf) > hi {
        k_hi -= 1;
    }
    (k_lo <= k_hi).then(|| ((target * nf).round() as usize).clamp(k_lo, k_hi))
}

/// C's signed distance at the nodes of a grid, evaluated once, and the nodes where the tool can
/// matter: those inside C or next to a node inside C (see [`mesh_parts`]). Each attempt evaluates
/// only the tool, only there; the one-piece test and the meshes read the same node values, so an
/// accepted R is one 6-connected piece of exactly the nodes its mesh encloses.
struct NodeField {
    grid: GridSpec,
    d_complete: Vec<f32>,
    /// Flat indices of the nodes inside C or 6-adjacent to one inside C, ascending.
    near_inside: Vec<usize>,
    /// Their positions, in the same order.
    near_points: Vec<Vec3>,
}

impl NodeField {
    fn new(complete: &dyn Solid, grid: GridSpec) -> Self {
        let nodes = grid.positions();
        let d_complete = complete.signed_distances(&nodes);
        let [nx, ny, nz] = grid.nodes;
        let inside = |v: usize| d_complete[v] < 0.0;
        let near_inside: Vec<usize> = (0..nodes.len())
            .into_par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .filter(|&v| {
                let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
                inside(v)
                    || (i > 0 && inside(v - 1))
                    || (i + 1 < nx && inside(v + 1))
                    || (j > 0 && inside(v - nx))
                    || (j + 1 < ny && inside(v + nx))
                    || (k > 0 && inside(v - nx * ny))
                    || (k + 1 < nz && inside(v + nx * ny))
            })
            .collect();
        let near_points = near_inside.iter().map(|&v| nodes[v]).collect();
        Self {
            grid,
            d_complete,
            near_inside,
            near_points,
        }
    }

    /// The tool's signed distance at [`NodeField::near_points`].
    fn tool_values(&self, tool: &FractureTool) -> Vec<f32> {
        tool.signed_distances(&self.near_points)
    }

    /// Number of 6-connected pieces of the nodes inside R (d_C < 0 and d_T < 0, the nodes its
    /// mesh encloses), counting stops at `limit`.
    fn restoration_pieces(&self, d_tool_near: &[f32], limit: usize) -> usize {
        let mut occupied = vec![false; self.grid.node_count()];
        for (&v, &t) in self.near_inside.iter().zip(d_tool_near) {
            occupied[v] = self.d_complete[v] < 0.0 && t < 0.0;
        }
        count_pieces(&mut occupied, self.grid.nodes, limit)
    }

    /// Meshes of C, F and R from C's values and the tool's values at the near nodes.
    fn meshes(&self, d_tool_near: &[f32]) -> PartMeshes {
        // NaN marks "not evaluated, not needed" (the tool's field is finite wherever it is asked).
        let mut d_tool = vec![f32::NAN; self.d_complete.len()];
        for (&v, &d) in self.near_inside.iter().zip(d_tool_near) {
            d_tool[v] = d;
        }
        // marching_cubes_closed is inside where the value exceeds the iso level: negate.
        let negated = |combine: &(dyn Fn(f32, f32) -> f32 + Sync)| -> Vec<f32> {
            self.d_complete
                .par_iter()
                .zip(&d_tool)
                .map(|(&c, &t)| if t.is_nan() { -c } else { -combine(c, t) })
                .collect()
        };
        let complete_values: Vec<f32> = self.d_complete.par_iter().map(|&c| -c).collect();
        PartMeshes {
            complete: marching_cubes_closed(&self.grid, &complete_values, 0.0),
            fractured: marching_cubes_closed(&self.grid, &negated(&|c, t| c.max(-t)), 0.0),
            restoration: marching_cubes_closed(&self.grid, &negated(&|c, t| c.max(t)), 0.0),
        }
    }
}

/// Counts 6-connected pieces of `true` nodes (x-fastest storage), clearing them as it goes;
/// stops once `limit` pieces are found.
fn count_pieces(occupied: &mut [bool], [nx, ny, nz]: [usize; 3], limit: usize) -> usize {
    let mut pieces = 0;
    let mut stack = Vec::new();
    for seed in 0..occupied.len() {
        if !occupied[seed] {
            continue;
        }
        pieces += 1;
        if pieces >= limit {
            return pieces;
        }
        occupied[seed] = false;
        stack.push(seed);
        while let Some(v) = stack.pop() {
            let (i, j, k) = (v % nx, (v / nx) % ny, v / (nx * ny));
            let mut visit = |n: usize| {
                if occupied[n] {
                    occupied[n] = false;
                    stack.push(n);
                }
            };
            if i > 0 {
                visit(v - 1);
            }
            if i + 1 < nx {
                visit(v + 1);
            }
            if j > 0 {
                visit(v - nx);
            }
            if j + 1 < ny {
                visit(v + nx);
            }
            if k > 0 {
                visit(v - nx * ny);
            }
            if k + 1 < nz {
                visit(v + nx * ny);
            }
        }
    }
    pieces
}

/// C's bounds, when they can carry a fracture.
fn checked_bounds(complete: &dyn Solid) -> Result<Aabb, FractureError> {
    let bounds = complete.bounds();
    if usable(&bounds) {
        Ok(bounds)
    } else {
        Err(FractureError::InvalidBounds {
            min: bounds.min.to_array(),
            max: bounds.max.to_array(),
        })
    }
}

/// Breaks `complete`: finds a tool that removes a fraction drawn from `config.removed`, as one
/// connected piece on the nodes of a grid with `config.connectivity_resolution()` nodes along C's
/// longest side, deterministically for `seed` (the search is described in the module docs).
pub fn fracture(
    complete: &dyn Solid,
    config: &FractureConfig,
    seed: u64,
) -> Result<Fracture, FractureError> {
    config.validate()?;
    let bounds = checked_bounds(complete)?;
    let field = NodeField::new(
        complete,
        meshing_grid(&bounds, config.connectivity_resolution()),
    );
    search(complete, &bounds, config, seed, &field, None).map(|(fracture, _)| fracture)
}

/// The search of [`fracture`] with the one-piece test on `field`; also returns the accepted
/// tool's values at the field's near nodes, so the caller can mesh without evaluating it again.
fn search(
    complete: &dyn Solid,
    bounds: &Aabb,
    config: &FractureConfig,
    seed: u64,
    field: &NodeField,
    shared_inside: Option<&[Vec3]>,
) -> Result<(Fracture, Vec<f32>), FractureError> {
    let (lo, hi) = (
        f64::from(*config.removed.start()),
        f64::from(*config.removed.end()),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let target = if lo < hi {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let drawn;
    let inside = match shared_inside {
        Some(points) => points,
        None => {
            drawn = inside_points(complete, bounds, config.volume_points, &mut rng)?;
            &drawn[..]
        }
    };
    let n = inside.len();
    let (mut disconnected, mut unreachable) = (0, 0);
    for attempt in 1..=config.max_attempts {
        let mut attempt_rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, u64::from(attempt)));
        let tool = place_tool(complete, bounds, inside, config, &mut attempt_rng);
        let values = tool.offsetless_values(inside);
        let offset = count_for_fraction(target, lo, hi, n)
            .and_then(|k| offset_for_count(&values, k))
            .filter(|&o| {
                (-config.max_shrink * tool.size..=config.max_growth * tool.size).contains(&o)
            });
        let Some(offset) = offset else {
            unreachable += 1;
            continue;
        };
        let tool = tool.with_offset(offset);
        // Measured with the final tool's own inside test, the one the labels will use.
        let removed = tool.contains_batch(inside).iter().filter(|&&t| t).count();
        let removed_fraction = removed as f64 / n as f64;
        if !(lo..=hi).contains(&removed_fraction) {
            unreachable += 1;
            continue;
        }
        let d_tool_near = field.tool_values(&tool);
        if field.restoration_pieces(&d_tool_near, 2) != 1 {
            disconnected += 1;
            continue;
        }
        let fracture = Fracture {
            tool,
            removed_fraction,
            target_fraction: target,
            attempts: attempt,
            seed,
            volume_points: n,
        };
        return Ok((fracture, d_tool_near));
    }
    Err(FractureError::NoValidFracture {
        attempts: config.max_attempts,
        disconnected,
        unreachable,
    })
}

/// Stream of [`mix_seed`] for the labelled samples of a fracture (attempts use 1..).
const SAMPLES_STREAM: u64 = u64::MAX;

/// Stream of [`mix_seed`] for [`PreparedSolid::share_inside_points`].
const SHARED_INSIDE_STREAM: u64 = u64::MAX - 1;

/// The grid on which C, F and R are meshed: `resolution` nodes along the longest side of C's
/// bounds, padded by one cell on every side so the surfaces close inside the grid.
pub fn meshing_grid(bounds: &Aabb, resolution: usize) -> GridSpec {
    let spacing = bounds.longest_side() / (resolution.max(2) - 1) as f32;
    let pad = Vec3::splat(spacing);
    GridSpec::covering(bounds.min - pad, bounds.max + pad, spacing)
}

/// Meshes of C, F and R on one grid. C is evaluated once at every node and the tool once at the
/// nodes where it can matter, and the three fields are combined from those values
/// (d_F = max(d_C, −d_T), d_R = max(d_C, d_T)): what meshing each [`FracturePart`] separately
/// would give, at a fraction of the cost. Watertight by [`marching_cubes_closed`].
///
/// Where to evaluate the tool: F and R are inside only where C is, so a node whose own d_C and
/// whose six neighbours' d_C are all non-negative is outside F and R, and so are its neighbours;
/// marching cubes reads node values only along cube edges and on faces with a sign change, where
/// every value it uses belongs to a node next to one of the other sign. Such a node keeps d_C as
/// its F and R value (correct sign, never read for a crossing).
pub fn mesh_parts(complete: &dyn Solid, tool: &FractureTool, grid: &GridSpec) -> PartMeshes {
    let field = NodeField::new(complete, *grid);
    field.meshes(&field.tool_values(tool))
}

/// Meshes of the complete shape, the fractured part and the restoration, in one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PartMeshes {
    /// C.
    pub complete: Mesh,
    /// F = C ∩ B.
    pub fractured: Mesh,
    /// R = C ∩ T.
    pub restoration: Mesh,
}

impl PartMeshes {
    /// All three meshes mapped through `f`.
    pub fn mapped(&self, f: impl Fn(Vec3) -> Vec3 + Copy) -> PartMeshes {
        PartMeshes {
            complete: self.complete.mapped(f),
            fractured: self.fractured.mapped(f),
            restoration: self.restoration.mapped(f),
        }
    }
}

/// A [`Similarity`] as plain numbers for JSON: rotation column-major, then scale, translation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SimilarityRecord {
    /// The 3×3 rotation, column-major.
    pub rotation: [f32; 9],
    /// Uniform scale.
    pub scale: f32,
    /// Translation applied after rotation and scale.
    pub translation: [f32; 3],
}

impl From<Similarity> for SimilarityRecord {
    fn from(s: Similarity) -> Self {
        Self {
            rotation: s.rotation.to_cols_array(),
            scale: s.scale,
            translation: s.translation.to_array(),
        }
    }
}

impl From<SimilarityRecord> for Similarity {
    fn from(r: SimilarityRecord) -> Self {
        Similarity {
            rotation: glam::Mat3::from_cols_array(&r.rotation),
            scale: r.scale,
            translation: Vec3::from(r.translation),
        }
    }
}

/// Volume and triangle count of each part's mesh (the mesh volume is in the output frame's units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeshFigures {
    /// Enclosed volume of the mesh.
    pub volume: f64,
    /// Triangles.
    pub triangles: usize,
    /// Connected components.
    pub components: usize,
}

impl MeshFigures {
    fn of(mesh: &Mesh) -> Self {
        Self {
            volume: mesh.volume(),
            triangles: mesh.triangles.len(),
            components: mesh.component_count(),
        }
    }
}

/// What `fracture.json` holds: enough to reproduce and audit a fracture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FractureSummary {
    /// The seed of the fracture.
    pub seed: u64,
    /// The fraction drawn from the configured range.
    pub target_fraction: f64,
    /// vol(R) / vol(C) on the Monte Carlo volume set.
    pub removed_fraction: f64,
    /// vol(R) / vol(C) from the meshes' volumes.
    pub mesh_removed_fraction: f64,
    /// Tool placements tried.
    pub attempts: u32,
    /// The tool, in the fracture frame.
    pub tool: FractureTool,
    /// The configuration used.
    pub config: FractureConfig,
    /// Maps the output frame (that of the input and of the written meshes) to the fracture frame,
    /// where the tool lives.
    pub fracture_from_output: SimilarityRecord,
    /// Maps the output frame to the model frame (F-normalised), as the samples store it.
    pub model_from_output: SimilarityRecord,
    /// The complete shape's mesh.
    pub complete: MeshFigures,
    /// The fractured part's mesh.
    pub fractured: MeshFigures,
    /// The restoration's mesh.
    pub restoration: MeshFigures,
}

/// A fractured shape: meshes of C, F and R, labelled samples and the fracture's summary.
#[derive(Debug, Clone)]
pub struct FractureOutput {
    /// C's mesh in the output frame (the input's own frame and units).
    pub complete: Mesh,
    /// F's mesh in the output frame.
    pub fractured: Mesh,
    /// R's mesh in the output frame.
    pub restoration: Mesh,
    /// Labelled samples in the model frame; their `model_from_frame` maps the output frame there.
    pub samples: SampleSet,
    /// The fracture, in the fracture frame.
    pub fracture: Fracture,
    /// Maps the output frame to the fracture frame (identity for [`fracture_solid`]).
    pub fracture_from_output: Similarity,
    /// The serialisable summary (`fracture.json`).
    pub summary: FractureSummary,
}

/// Fractures a solid and produces everything a data set stores: [`fracture`], meshes of C, F and
/// R at `config.resolution` (see [`mesh_parts`]) and `config.samples` labelled samples in the
/// F-normalised model frame. The output frame is the solid's own frame.
pub fn fracture_solid(
    complete: &dyn Solid,
    config: &FractureConfig,
    seed: u64,
) -> Result<FractureOutput, FractureError> {
    config.validate()?;
    PreparedSolid::new(complete, config.resolution)?.fracture(config, seed)
}

/// A solid with its field on the meshing grid computed once, for several fractures of one
/// shape: on a mesh file that field is a 128³ grid of winding numbers (seconds), while the
/// fracture itself costs a fraction of that.
pub struct PreparedSolid<'a> {
    complete: &'a dyn Solid,
    bounds: Aabb,
    field: NodeField,
    /// Monte Carlo points inside C shared by every fracture ([`PreparedSolid::share_inside_points`]);
    /// None: each fracture draws its own from its seed, as [`fracture_solid`] does.
    shared_inside: Option<Vec<Vec3>>,
}

impl<'a> PreparedSolid<'a> {
    /// Evaluates `complete` on the meshing grid of `resolution` nodes per axis.
    pub fn new(complete: &'a dyn Solid, resolution: usize) -> Result<Self, FractureError> {
        let bounds = checked_bounds(complete)?;
        let field = NodeField::new(complete, meshing_grid(&bounds, resolution));
        Ok(Self {
            complete,
            bounds,
            field,
            shared_inside: None,
        })
    }

    /// Draws `count` points inside C once (seeded by `seed`) for every later fracture's
    /// removed-volume estimate, instead of a fresh draw per fracture: on a mesh file a thin-walled
    /// part needs millions of winding numbers to find them. Each fracture's estimate stays
    /// unbiased; fractures of one solid then share their Monte Carlo error.
    pub fn share_inside_points(&mut self, count: usize, seed: u64) -> Result<(), FractureError> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, SHARED_INSIDE_STREAM));
        self.shared_inside = Some(inside_points(self.complete, &self.bounds, count, &mut rng)?);
        Ok(())
    }

    /// [`fracture_solid`] with this field; `config.resolution` must be the one it was made at.
    pub fn fracture(
        &self,
        config: &FractureConfig,
        seed: u64,
    ) -> Result<FractureOutput, FractureError> {
        config.validate()?;
        let (complete, field) = (self.complete, &self.field);
        if field.grid != meshing_grid(&self.bounds, config.resolution) {
            return Err(FractureError::InvalidConfig(format!(
                "the solid was prepared at another resolution than {}",
                config.resolution
            )));
        }
        let (fracture, meshes) = if config.connectivity_resolution() == config.resolution {
            let (fracture, d_tool_near) = search(
                complete,
                &self.bounds,
                config,
                seed,
                field,
                self.shared_inside.as_deref(),
            )?;
            (fracture, field.meshes(&d_tool_near))
        } else {
            let fracture = fracture(complete, config, seed)?;
            (fracture, field.meshes(&field.tool_values(&fracture.tool)))
        };
        for (mesh, part) in [
            (&meshes.complete, "complete"),
            (&meshes.fractured, "fractured"),
            (&meshes.restoration, "restoration"),
        ] {
            if mesh.is_empty() {
                return Err(FractureError::EmptyPartMesh {
                    part,
                    resolution: config.resolution,
                });
            }
        }
        let model_from_fracture =
            Similarity::normalizing_mesh_to(&meshes.fractured, UpAxis::Y, config.frame_side)
                .ok_or(FractureError::EmptyPartMesh {
                    part: "fractured",
                    resolution: config.resolution,
                })?;
        let samples = generate_samples(
            complete,
            &fracture.tool,
            (&meshes.complete, &meshes.fractured, &meshes.restoration),
            &model_from_fracture,
            config.samples,
            mix_seed(seed, SAMPLES_STREAM),
        )?;
        Ok(assemble(
            fracture,
            meshes,
            samples,
            Similarity::IDENTITY,
            config,
        ))
    }
}

/// Builds the output from meshes and samples in the fracture frame, mapping both to the output
/// frame through `fracture_from_output`.
fn assemble(
    fracture: Fracture,
    meshes: PartMeshes,
    mut samples: SampleSet,
    fracture_from_output: Similarity,
    config: &FractureConfig,
) -> FractureOutput {
    let meshes = if fracture_from_output == Similarity::IDENTITY {
        meshes
    } else {
        meshes.mapped(|p| fracture_from_output.to_caller(p))
    };
    samples.model_from_frame = fracture_from_output.then(&samples.model_from_frame);
    let complete = MeshFigures::of(&meshes.complete);
    let fractured = MeshFigures::of(&meshes.fractured);
    let restoration = MeshFigures::of(&meshes.restoration);
    let summary = FractureSummary {
        seed: fracture.seed,
        target_fraction: fracture.target_fraction,
        removed_fraction: fracture.removed_fraction,
        mesh_removed_fraction: restoration.volume / complete.volume,
        attempts: fracture.attempts,
        tool: fracture.tool,
        config: config.clone(),
        fracture_from_output: fracture_from_output.into(),
        model_from_output: samples.model_from_frame.into(),
        complete,
        fractured,
        restoration,
    };
    FractureOutput {
        complete: meshes.complete,
        fractured: meshes.fractured,
        restoration: meshes.restoration,
        samples,
        fracture,
        fracture_from_output,
        summary,
    }
}

/// Fractures a user's mesh (any mesh: open, multi-part or messy; its inside is the generalised
/// winding number). The mesh is normalised first (Y up, bounding box centred, longest side 1), so
/// the tool's scale is relative to a unit shape; the fracture happens in that frame and the
/// meshes come back in the mesh's own frame and units. The samples are in the F-normalised model
/// frame, with `model_from_frame` mapping the mesh's frame there.
pub fn fracture_mesh(
    mesh: &Mesh,
    config: &FractureConfig,
    seed: u64,
) -> Result<FractureOutput, FractureError> {
    fracture_mesh_seeds(mesh, config, &[seed])?
        .pop()
        .expect("one seed, one result")
}

/// [`fracture_mesh`] once per seed, sharing the mesh's winding numbers on the meshing grid and,
/// for two seeds or more, the Monte Carlo points inside it
/// ([`PreparedSolid::share_inside_points`]).
/// The outer error is about the mesh or the configuration; each fracture has its own result.
pub fn fracture_mesh_seeds(
    mesh: &Mesh,
    config: &FractureConfig,
    seeds: &[u64],
) -> Result<Vec<Result<FractureOutput, FractureError>>, FractureError> {
    config.validate()?;
    mesh.validate().map_err(|_| FractureError::DegenerateMesh)?;
    let fracture_from_input =
        Similarity::normalizing_mesh(mesh, UpAxis::Y).ok_or(FractureError::DegenerateMesh)?;
    let normalized = fracture_from_input.mesh_to_model(mesh);
    let solid = WindingNumber::new(&normalized);
    let mut prepared = PreparedSolid::new(&solid, config.resolution)?;
    // One fracture draws its own points, exactly as `fracture_solid` does; several share them.
    if let [first, _, ..] = seeds {
        prepared.share_inside_points(config.volume_points, *first)?;
    }
    Ok(seeds
        .iter()
        .map(|&seed| {
            let output = prepared.fracture(config, seed)?;
            Ok(assemble(
                output.fracture,
                PartMeshes {
                    complete: output.complete,
                    fractured: output.fractured,
                    restoration: output.restoration,
                },
                output.samples,
                fracture_from_input,
                config,
            ))
        })
        .collect())
}
