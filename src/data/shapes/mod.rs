//! Procedural shape classes: our stand-in for ShapeNet (METHOD.md §6).
//!
//! Every class draws its parameters from a seeded [`ChaCha8Rng`] and builds one exact implicit
//! function from the primitives and operators in [`sdf`]: one connected solid, at least
//! [`MIN_FEATURE_THICKNESS`] thick everywhere, with no enclosed voids, so that marching cubes
//! meshes it watertight and in one piece. The solid is built in a raw frame (Y up, standing on
//! `y = 0`) where its bounding box is known analytically, then scaled and translated into the
//! model frame of METHOD.md §1: box centred at the origin, longest side exactly 1, base at
//! `y = bounds().min.y`.
//!
//! To look at them without a binary, `cargo test --lib data::shapes -- --ignored write_previews`
//! writes an STL mesh (128 nodes), two ray-marched PGM views and the parameters (JSON) of the
//! first seeds of every class into `target/shape-previews/` (`SHAPE_PREVIEWS=N` seeds per class);
//! `stress_many_seeds` runs every test check on `SHAPE_STRESS_SEEDS` seeds per class.
//!
//! ```
//! use shapemend::data::shapes::{ProceduralShape, ShapeClass};
//! use shapemend::geometry::{Occupancy, Solid};
//!
//! let mug = ProceduralShape::generate(ShapeClass::Mug, 7);
//! assert!((mug.bounds().longest_side() - 1.0).abs() < 1e-5);
//! assert!(!mug.contains(glam::Vec3::splat(0.9))); // outside the unit box
//! let mesh = mug.mesh(64);
//! assert!(mesh.topology().is_watertight());
//! println!("{}", mug.parameters());
//! ```

pub mod sdf;

mod bottle;
mod chair;
mod cup;
mod mug;
mod table;
mod vase;

use std::fmt;
use std::str::FromStr;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Map, Value};
use thiserror::Error;

use crate::geometry::marching_cubes::mesh_solid;
use crate::geometry::transform::NORMALIZED_LONGEST_SIDE;
use crate::geometry::{Aabb, GridSpec, Mesh, Occupancy, Solid};

/// Thinnest wall, leg, handle or plate any class produces, in model units (longest side 1):
/// two cells of a 96³ grid, so marching cubes at 96–128 nodes resolves every part.
pub const MIN_FEATURE_THICKNESS: f32 = 0.02;

/// Grid cells added around [`Solid::bounds`] on every side when meshing, so the surface never
/// touches the border of the grid.
const MESH_MARGIN_CELLS: f32 = 2.0;

/// Rounds of the fixed-point iteration that sizes thicknesses relative to the final longest
/// side (thicknesses change the box slightly, the box sets the thicknesses' unit).
const SIZING_ROUNDS: usize = 4;

/// A procedural object class.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum ShapeClass {
    /// A mug: walled cup with a bottom and zero to two handles.
    Mug,
    /// A bottle: hollow body, shoulder and neck open at the top.
    Bottle,
    /// A vase (open, hollow) or a jar (closed, with a lid and knob).
    Vase,
    /// A table: round or rectangular top on four legs or a pedestal.
    Table,
    /// A chair: seat, four legs, a back and optional arms.
    Chair,
    /// A cup without handle: a stemmed glass (bowl, stem, foot) or a tumbler.
    Cup,
}

/// A class name that [`ShapeClass::from_name`] does not know.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown shape class {given:?}; valid classes are: mug, bottle, vase, table, chair, cup")]
pub struct UnknownShapeClass {
    /// The name that was given.
    pub given: String,
}

impl ShapeClass {
    /// Every class, in a fixed order.
    pub const ALL: [ShapeClass; 6] = [
        Self::Mug,
        Self::Bottle,
        Self::Vase,
        Self::Table,
        Self::Chair,
        Self::Cup,
    ];

    /// Lower-case name, as used on the command line and in file names.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mug => "mug",
            Self::Bottle => "bottle",
            Self::Vase => "vase",
            Self::Table => "table",
            Self::Chair => "chair",
            Self::Cup => "cup",
        }
    }

    /// The class called `name` (case-insensitive, surrounding spaces ignored).
    pub fn from_name(name: &str) -> Result<Self, UnknownShapeClass> {
        let wanted = name.trim();
        Self::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(wanted))
            .ok_or_else(|| UnknownShapeClass {
                given: name.to_string(),
            })
    }

    /// Stream of the seeded generator, so equal seeds of different classes draw independently.
    fn stream(self) -> u64 {
        self as u64 + 1
    }
}

impl fmt::Display for ShapeClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ShapeClass {
    type Err = UnknownShapeClass;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s)
    }
}

/// One generated object: an exact implicit solid in the model frame.
#[derive(Debug, Clone)]
pub struct ProceduralShape {
    class: ShapeClass,
    seed: u64,
    geometry: ClassGeometry,
    /// Raw frame → model frame: `model = raw * scale + translation`.
    scale: f32,
    translation: Vec3,
    bounds: Aabb,
    parameters: Value,
}

impl ProceduralShape {
    /// The shape of `class` drawn from `seed`; the same pair always gives the same shape.
    pub fn generate(class: ShapeClass, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(class.stream());
        let design = Design::sample(class, &mut rng);
        let mut unit = 1.0;
        let mut geometry = design.build(unit);
        for _ in 0..SIZING_ROUNDS {
            unit = geometry.raw_bounds().longest_side();
            geometry = design.build(unit);
        }
        let raw = geometry.raw_bounds();
        let scale = NORMALIZED_LONGEST_SIDE / raw.longest_side();
        let translation = -raw.center() * scale;
        let bounds = Aabb::new(raw.min * scale + translation, raw.max * scale + translation);

        let mut parameters = Map::new();
        parameters.insert("class".into(), class.name().into());
        parameters.insert("seed".into(), seed.into());
        parameters.insert("raw_to_model_scale".into(), f64::from(scale).into());
        let mut writer = ParameterWriter::new(scale);
        geometry.describe(&mut writer);
        parameters.extend(writer.finish());
        Self {
            class,
            seed,
            geometry,
            scale,
            translation,
            bounds,
            parameters: Value::Object(parameters),
        }
    }

    /// The class it was drawn from.
    pub fn class(&self) -> ShapeClass {
        self.class
    }

    /// The seed it was drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Every sampled parameter by name (lengths in model units, angles in degrees, variants as
    /// strings), plus class, seed and the raw-to-model scale: what a manifest records.
    pub fn parameters(&self) -> serde_json::Value {
        self.parameters.clone()
    }

    /// Marching-cubes mesh of the solid with `nodes_per_axis` nodes along the longest side of a
    /// grid slightly larger than [`Solid::bounds`] (fewer along the shorter sides). Watertight.
    pub fn mesh(&self, nodes_per_axis: usize) -> Mesh {
        mesh_solid(self, &self.mesh_grid(nodes_per_axis))
    }

    /// The grid [`ProceduralShape::mesh`] samples: the bounds grown by two cells on every side,
    /// `nodes_per_axis` nodes on the longest side.
    pub fn mesh_grid(&self, nodes_per_axis: usize) -> GridSpec {
        let cells = (nodes_per_axis.max(2 * MESH_MARGIN_CELLS as usize + 3) - 1) as f32;
        let spacing = self.bounds.longest_side() / (cells - 2.0 * MESH_MARGIN_CELLS);
        let margin = Vec3::splat(spacing * MESH_MARGIN_CELLS);
        // A tiny shortening keeps rounding from adding a node beyond the requested count.
        let max = self.bounds.max + margin - Vec3::splat(spacing * 1e-3);
        GridSpec::covering(self.bounds.min - margin, max, spacing)
    }

    /// The raw-frame point (where the class builds its solid) of a model-frame point.
    fn raw_point(&self, p: Vec3) -> Vec3 {
        (p - self.translation) / self.scale
    }
}

impl Occupancy for ProceduralShape {
    fn contains(&self, p: Vec3) -> bool {
        self.signed_distance(p) < 0.0
    }
}

impl Solid for ProceduralShape {
    fn signed_distance(&self, p: Vec3) -> f32 {
        self.geometry.signed_distance(self.raw_point(p)) * self.scale
    }

    fn bounds(&self) -> Aabb {
        self.bounds
    }
}

/// The sampled design of one class: everything random, before sizes are resolved.
#[derive(Debug, Clone)]
enum Design {
    Mug(mug::MugDesign),
    Bottle(bottle::BottleDesign),
    Vase(vase::VaseDesign),
    Table(table::TableDesign),
    Chair(chair::ChairDesign),
    Cup(cup::CupDesign),
}

impl Design {
    fn sample(class: ShapeClass, rng: &mut ChaCha8Rng) -> Self {
        match class {
            ShapeClass::Mug => Self::Mug(mug::MugDesign::sample(rng)),
            ShapeClass::Bottle => Self::Bottle(bottle::BottleDesign::sample(rng)),
            ShapeClass::Vase => Self::Vase(vase::VaseDesign::sample(rng)),
            ShapeClass::Table => Self::Table(table::TableDesign::sample(rng)),
            ShapeClass::Chair => Self::Chair(chair::ChairDesign::sample(rng)),
            ShapeClass::Cup => Self::Cup(cup::CupDesign::sample(rng)),
        }
    }

    /// The solid with thicknesses given as fractions of `unit`, the raw longest side.
    fn build(&self, unit: f32) -> ClassGeometry {
        match self {
            Self::Mug(d) => ClassGeometry::Mug(d.build(unit)),
            Self::Bottle(d) => ClassGeometry::Bottle(d.build(unit)),
            Self::Vase(d) => ClassGeometry::Vase(d.build(unit)),
            Self::Table(d) => ClassGeometry::Table(d.build(unit)),
            Self::Chair(d) => ClassGeometry::Chair(d.build(unit)),
            Self::Cup(d) => ClassGeometry::Cup(d.build(unit)),
        }
    }
}

/// A built solid in its raw frame.
#[derive(Debug, Clone)]
enum ClassGeometry {
    Mug(mug::Mug),
    Bottle(bottle::Bottle),
    Vase(vase::Vase),
    Table(table::Table),
    Chair(chair::Chair),
    Cup(cup::Cup),
}

/// What every class's built solid provides, in its raw frame.
trait RawSolid {
    /// Signed distance (1-Lipschitz, exact sign).
    fn signed_distance(&self, p: Vec3) -> f32;
    /// Exact bounding box of the solid.
    fn raw_bounds(&self) -> Aabb;
    /// Records the parameters.
    fn describe(&self, out: &mut ParameterWriter);
    /// Points known to be inside and outside, for the tests.
    #[cfg(test)]
    fn probes(&self) -> Probes;
}

impl ClassGeometry {
    fn as_raw(&self) -> &dyn RawSolid {
        match self {
            Self::Mug(s) => s,
            Self::Bottle(s) => s,
            Self::Vase(s) => s,
            Self::Table(s) => s,
            Self::Chair(s) => s,
            Self::Cup(s) => s,
        }
    }

    #[inline]
    fn signed_distance(&self, p: Vec3) -> f32 {
        // A direct match (not the trait object) lets each class's function inline here.
        match self {
            Self::Mug(s) => s.signed_distance(p),
            Self::Bottle(s) => s.signed_distance(p),
            Self::Vase(s) => s.signed_distance(p),
            Self::Table(s) => s.signed_distance(p),
            Self::Chair(s) => s.signed_distance(p),
            Self::Cup(s) => s.signed_distance(p),
        }
    }

    fn raw_bounds(&self) -> Aabb {
        self.as_raw().raw_bounds()
    }

    fn describe(&self, out: &mut ParameterWriter) {
        self.as_raw().describe(out)
    }
}

/// Points a class knows to be inside or outside its solid (raw frame).
#[cfg(test)]
#[derive(Debug, Default)]
struct Probes {
    inside: Vec<Vec3>,
    outside: Vec<Vec3>,
}

/// Collects named parameters; lengths are converted from the raw frame to model units.
struct ParameterWriter {
    scale: f32,
    map: Map<String, Value>,
}

impl ParameterWriter {
    fn new(scale: f32) -> Self {
        Self {
            scale,
            map: Map::new(),
        }
    }

    /// A raw-frame length, stored in model units.
    fn length(&mut self, name: &str, raw: f32) {
        self.number(name, raw * self.scale);
    }

    /// A dimensionless number (ratio, fraction, factor).
    fn number(&mut self, name: &str, value: f32) {
        // Rounded through f32's shortest decimal so manifests read 0.25, not 0.2500000037.
        let v: f64 = format!("{value}").parse().unwrap_or(f64::from(value));
        self.map.insert(name.into(), v.into());
    }

    /// An angle in radians, stored in degrees.
    fn angle(&mut self, name: &str, radians: f32) {
        self.number(name, radians.to_degrees());
    }

    /// A count.
    fn count(&mut self, name: &str, n: usize) {
        self.map.insert(name.into(), n.into());
    }

    /// A discrete variant.
    fn variant(&mut self, name: &str, value: &str) {
        self.map.insert(name.into(), value.into());
    }

    fn finish(self) -> Map<String, Value> {
        self.map
    }
}

/// Uniform draw from `[lo, hi)` (just `lo` when the range is empty).
fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo).max(0.0) * rng.random::<f32>()
}

/// True with probability `p`.
fn chance(rng: &mut ChaCha8Rng, p: f32) -> bool {
    rng.random::<f32>() < p
}

/// `value` clamped into `[lo, hi]`, preferring `lo` when the interval is empty.
fn clamp_low(value: f32, lo: f32, hi: f32) -> f32 {
    value.min(hi).max(lo)
}

#[cfg(test)]
mod tests;
