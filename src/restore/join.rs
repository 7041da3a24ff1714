//! The join: a restoration whose break face is the user's own fractured part F.
//!
//! The networks' restoration o_C·(1 − o_B) knows nothing of the mesh the user holds: where the
//! break network's surface and F's real fracture face disagree, a printed part overlaps F or
//! leaves a gap, and the break network can put restoration volume inside F or far from the
//! break. The join takes the restoration as the predicted completion Ĉ minus the user's F (the
//! winding-number inside test of F, robust on open and messy meshes), so the part meets F's
//! fracture face exactly.
//!
//! Ĉ \ F also keeps every place where Ĉ is larger than F for another reason than the break (a
//! completion a little taller than the object, say). Optionally ([`JoinConfig::break_margin`])
//! the break network confines the restoration to a dilation of its own restoration region,
//! 1 − o_B above `σ(−break_margin)` (a shift of the break logit). By default it does not: on the
//! shipped mug example the confinement at o_B < 0.9 cut the plug to a third of the hole (CD(R)
//! 109 ×1e-4 against 1.7 without it, see models/README.md), while the piece filter
//! ([`FractureJoin::piece_that_continues_f`]) already drops the overshoots away from the break.
//!
//! Ĉ never follows F's outer skin exactly. Where it bulges past the skin, Ĉ \ F would leave a
//! thin shell over F that no user wants printed. So every triangle of F is classified once: a
//! *fracture-face* triangle has Ĉ (and, when confined, the dilated restoration region) on its
//! outer side: the completion continues past F there, so that is where the piece is missing.
//! A *skin* triangle does not. Points outside F that are
//! within [`JoinConfig::sliver`] of a skin triangle are cut from the restoration; next to the
//! fracture face nothing is cut, so the part stays flush with F there.
//!
//! The result is an occupancy field (`min` of the three conditions, each a linear ramp of its
//! distance through 0.5 at its surface), so the extraction meshes it like any network field.

use std::sync::Arc;

use glam::Vec3;
use rayon::prelude::*;

use super::extract::largest_components;
use crate::geometry::point_grid::PointGrid;
use crate::geometry::sampling::sample_box;
use crate::geometry::winding::WindingNumber;
use crate::geometry::{Mesh, Occupancy};

/// Settings of the join, in model units (the fractured part's longest side is 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoinConfig {
    /// Thickness below which Ĉ's overshoot past F's skin is cut away, and the distance past a
    /// triangle at which Ĉ is probed to tell fracture face from skin.
    pub sliver: f32,
    /// Half-width of the linear ramps that turn distances into occupancies; wide enough that a
    /// coarse extraction level sees the ramp near the iso level.
    pub ramp: f32,
    /// Shift of the break logit that dilates the networks' restoration region and confines the
    /// restoration to it (`None`, the default: no confinement, the restoration is all of
    /// Ĉ \ F but the slivers).
    pub break_margin: Option<f32>,
    /// Depth of the overshoot over F's skin that is cut along the skin's outward normal
    /// ([`SkinDepth::Off`]: only the `sliver`). A triangle is fracture face only where Ĉ also
    /// reaches this far past it, and Ĉ is cut up to this distance from a skin triangle inside
    /// the cone of [`SKIN_CONE_COS`] around its outward normal: a true restoration meets F's
    /// skin only sideways (it continues the surface), never on its outer side.
    pub skin_depth: SkinDepth,
}

/// The skin cut's depth: the model's recommendation, none, or a given depth.
///
/// The cut helps where a class's completion overshoots F's skin (a thin table top) and costs
/// where the completion is right (mugs), so a model file records the depth chosen for its class
/// by measurement ([`crate::model::file::RestoreDefaults`]) and this default follows it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum SkinDepth {
    /// The depth the model file recommends (no cut when it recommends none), filled in by
    /// [`crate::restore::options::RestoreOptions::for_model`]; a job on bare networks, which
    /// carry no recommendation, does not cut.
    #[default]
    Model,
    /// No cut beyond the sliver.
    Off,
    /// Cut to this depth, in model units (the fractured part's longest side is 1).
    Depth(f32),
}

impl SkinDepth {
    /// A chosen depth: 0 is no cut, anything else that depth (which validation then checks).
    pub fn from_depth(depth: f32) -> Self {
        if depth == 0.0 {
            Self::Off
        } else {
            Self::Depth(depth)
        }
    }

    /// `Model` replaced by `recommended` (a depth, or `Off` for none); other values kept.
    pub fn resolve(self, recommended: Option<f32>) -> Self {
        match self {
            Self::Model => recommended.map_or(Self::Off, Self::Depth),
            chosen => chosen,
        }
    }

    /// The depth that is cut, if any (`Model` unresolved cuts nothing).
    pub fn depth(self) -> Option<f32> {
        match self {
            Self::Depth(depth) => Some(depth),
            Self::Model | Self::Off => None,
        }
    }
}

/// Cosine of the half-angle (45°) of the cone around a skin triangle's outward normal in which
/// [`JoinConfig::skin_depth`] cuts.
pub const SKIN_CONE_COS: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// Default [`JoinConfig::sliver`]: 2 % of the fractured part's longest side.
pub const DEFAULT_SLIVER: f32 = 0.02;

/// Default [`JoinConfig::ramp`] (about one coarse extraction cell).
pub const DEFAULT_RAMP: f32 = 0.03;

impl Default for JoinConfig {
    fn default() -> Self {
        Self {
            sliver: DEFAULT_SLIVER,
            ramp: DEFAULT_RAMP,
            break_margin: None,
            skin_depth: SkinDepth::Model,
        }
    }
}

/// The networks' occupancies o_C and o_B at a batch of model-frame points.
pub type NetworkOccupancies<'a> = dyn FnMut(&[Vec3]) -> (Vec<f32>, Vec<f32>) + 'a;

/// The dilated restoration region's occupancy σ(−b + margin) from o_B = σ(b).
fn break_gate(break_occupancy: f32, margin: Option<f32>) -> f32 {
    let Some(margin) = margin else {
        return 1.0;
    };
    let o = break_occupancy.clamp(1e-7, 1.0 - 1e-7);
    let logit = (o / (1.0 - o)).ln();
    1.0 / (1.0 + (logit - margin).exp())
}

/// Points handed to one rayon task.
const MIN_POINTS_PER_TASK: usize = 256;

/// Below this value of the networks' (gated) field a point is outside the restoration whatever
/// F says, and the distance queries are skipped.
const SKIP_BELOW: f32 = 0.2;

/// The fractured part with its triangles classified against one predicted completion.
#[derive(Debug, Clone)]
pub struct FractureJoin {
    fractured: Arc<WindingNumber>,
    /// Per triangle of `fractured` (its own order): true on the fracture face.
    fracture_face: Vec<bool>,
    /// Per triangle: its centroid and outward unit normal.
    sides: Arc<TriangleSides>,
    config: JoinConfig,
    /// The skin cut's depth (finite and positive), if it cuts.
    skin_depth: Option<f32>,
}

impl JoinConfig {
    /// These settings with every non-finite or non-positive distance replaced by its default,
    /// and a non-finite break margin by none: what a [`FractureJoin`] uses.
    pub fn sanitized(self) -> Self {
        let defaults = Self::default();
        let positive = |v: f32, default: f32| if v.is_finite() && v > 0.0 { v } else { default };
        Self {
            sliver: positive(self.sliver, defaults.sliver),
            ramp: positive(self.ramp, defaults.ramp),
            break_margin: self.break_margin.filter(|m| m.is_finite()),
            skin_depth: self.skin_depth,
        }
    }
}

/// Every triangle of F with its centroid and outward unit normal (`None` for a degenerate
/// triangle). The outer side is found by F's inside test a quarter of the sliver off the
/// triangle, not by its winding order, because users' meshes are not always consistently
/// oriented. It depends on F and the sliver alone, so a job finds it once for its TTT labels
/// and all its extractions (one inside test per triangle).
#[derive(Debug, Clone)]
pub struct TriangleSides {
    sliver: f32,
    sides: Vec<Option<(Vec3, Vec3)>>,
}

impl TriangleSides {
    /// The sides of `fractured`'s triangles for a join whose (sanitized) sliver is `sliver`.
    pub fn new(fractured: &WindingNumber, sliver: f32) -> Self {
        let side_step = 0.25 * sliver;
        let sides = fractured
            .triangles()
            .par_iter()
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|&[a, b, c]| {
                let normal = (b - a).cross(c - a).try_normalize()?;
                let centroid = (a + b + c) / 3.0;
                let outward = if fractured.is_inside(centroid + side_step * normal) {
                    -normal
                } else {
                    normal
                };
                Some((centroid, outward))
            })
            .collect();
        Self { sliver, sides }
    }

    /// The sliver these sides were found for.
    pub fn sliver(&self) -> f32 {
        self.sliver
    }

    /// The outward unit normal of `triangle` (zero for a degenerate one).
    fn outward(&self, triangle: usize) -> Vec3 {
        self.sides[triangle].map_or(Vec3::ZERO, |(_, outward)| outward)
    }
}

impl FractureJoin {
    /// Classifies the triangles of `fractured` (model frame) with the networks' occupancies
    /// (`networks`: model-frame points in, o_C and o_B out), probing each triangle's outer side
    /// at `config.sliver`. Non-finite settings fall back to the defaults.
    pub fn new(
        fractured: Arc<WindingNumber>,
        config: JoinConfig,
        networks: &mut NetworkOccupancies<'_>,
    ) -> Self {
        Self::with_sides(fractured, None, config, networks)
    }

    /// [`FractureJoin::new`] reusing the triangles' sides found before (by an earlier join of
    /// the same F: [`FractureJoin::sides`]); sides found for another sliver, another mesh's, or
    /// none are found here.
    pub fn with_sides(
        fractured: Arc<WindingNumber>,
        sides: Option<Arc<TriangleSides>>,
        config: JoinConfig,
        networks: &mut NetworkOccupancies<'_>,
    ) -> Self {
        let config = config.sanitized();
        let sides = sides
            .filter(|s| s.sliver == config.sliver && s.sides.len() == fractured.triangles().len())
            .unwrap_or_else(|| Arc::new(TriangleSides::new(&fractured, config.sliver)));
        let skin_depth = config
            .skin_depth
            .depth()
            .filter(|d| d.is_finite() && *d > 0.0);
        let probes_at = |depth: f32| -> Vec<Vec3> {
            sides
                .sides
                .iter()
                .map(|n| n.map_or(Vec3::ZERO, |(c, out)| c + depth * out))
                .collect()
        };
        let (complete, break_) = networks(&probes_at(config.sliver));
        let mut fracture_face: Vec<bool> = sides
            .sides
            .iter()
            .zip(complete.iter().zip(&break_))
            .map(|(n, (&c, &b))| {
                n.is_some() && c >= 0.5 && break_gate(b, config.break_margin) >= 0.5
            })
            .collect();
        if let Some(depth) = skin_depth.filter(|&d| d > config.sliver) {
            let (deep, _) = networks(&probes_at(depth));
            let reaches: Vec<bool> = fracture_face
                .iter()
                .zip(&deep)
                .map(|(&face, &c)| face && c >= 0.5)
                .collect();
            fracture_face = keep_near_deep_faces(&sides.sides, &fracture_face, &reaches, depth);
        }
        Self {
            fractured,
            fracture_face,
            sides,
            config,
            skin_depth,
        }
    }

    /// The sides of F's triangles this join used, for a later join of the same F.
    pub fn sides(&self) -> Arc<TriangleSides> {
        Arc::clone(&self.sides)
    }

    /// Share of F's area on the fracture face (0 when F has no area).
    pub fn fracture_face_share(&self) -> f32 {
        let area = |t: &[Vec3; 3]| 0.5 * (t[1] - t[0]).cross(t[2] - t[0]).length();
        let (mut face, mut total) = (0.0f64, 0.0f64);
        for (t, &on_face) in self.fractured.triangles().iter().zip(&self.fracture_face) {
            let a = f64::from(area(t));
            total += a;
            if on_face {
                face += a;
            }
        }
        if total > 0.0 {
            (face / total) as f32
        } else {
            0.0
        }
    }

    /// The joined restoration's occupancy at `points` given the networks' o_C and o_B there:
    /// `min(o_C, dilated 1 − o_B, outside F, clear of F's skin)`. Panics if the lengths differ.
    pub fn restoration_occupancy(
        &self,
        points: &[Vec3],
        complete: &[f32],
        break_: &[f32],
    ) -> Vec<f32> {
        self.occupancy_at(points, complete, break_, None)
    }

    /// [`Self::restoration_occupancy`] at points the caller knows to lie outside F (F's own
    /// labelled samples), without their inside tests.
    pub fn restoration_occupancy_outside_f(
        &self,
        points: &[Vec3],
        complete: &[f32],
        break_: &[f32],
    ) -> Vec<f32> {
        self.occupancy_at(points, complete, break_, Some(false))
    }

    /// The joined field; `known_inside` replaces every point's inside test of F when given.
    fn occupancy_at(
        &self,
        points: &[Vec3],
        complete: &[f32],
        break_: &[f32],
        known_inside: Option<bool>,
    ) -> Vec<f32> {
        assert_eq!(points.len(), complete.len(), "one o_C per point");
        assert_eq!(points.len(), break_.len(), "one o_B per point");
        let ramp = |distance: f32| (0.5 + distance / (2.0 * self.config.ramp)).clamp(0.0, 1.0);
        points
            .par_iter()
            .zip(complete.par_iter().zip(break_.par_iter()))
            .with_min_len(MIN_POINTS_PER_TASK)
            .map(|(&p, (&c, &b))| {
                let c = c.min(break_gate(b, self.config.break_margin));
                // Well outside the networks' region the distance terms cannot matter: a value
                // below the iso level stays below it, and only sets how marching cubes places a
                // crossing towards a neighbour that the networks' field bounds as well.
                if c < SKIP_BELOW {
                    return c;
                }
                let (triangle, closest, distance) = self.fractured.closest_triangle(p);
                if !distance.is_finite() {
                    return c;
                }
                if known_inside.unwrap_or_else(|| self.fractured.is_inside(p)) {
                    return c.min(ramp(-distance));
                }
                let mut value = c.min(ramp(distance));
                if !self.fracture_face[triangle] {
                    value = value.min(ramp(distance - self.config.sliver));
                    if let Some(depth) = self.skin_depth {
                        let along = (p - closest).dot(self.sides.outward(triangle));
                        if along >= SKIN_CONE_COS * distance {
                            value = value.min(ramp(distance - depth));
                        }
                    }
                }
                value
            })
            .collect()
    }
}

/// The fracture face under the skin cut: a triangle that Ĉ passes by the sliver (`shallow`) stays
/// fracture face when Ĉ also reaches `depth` past it (`deep`) or past a triangle of the shallow
/// face whose centroid lies within `depth` of its own. The relief of a real fracture face tilts
/// single triangles so far that their deep probe leaves a thin part sideways; cutting behind
/// those opened gaps all along the break (stop 19: the interface 2.5–4× farther on chairs and
/// vases). An overshoot over the skin fails the deep probe over its whole area, so only a band
/// `depth` wide along the rim of the true face is spared there.
fn keep_near_deep_faces(
    normals: &[Option<(Vec3, Vec3)>],
    shallow: &[bool],
    deep: &[bool],
    depth: f32,
) -> Vec<bool> {
    let mut grid = PointGrid::new(depth);
    for (normal, &reaches) in normals.iter().zip(deep) {
        if let (Some((centroid, _)), true) = (normal, reaches) {
            grid.insert(*centroid, ());
        }
    }
    normals
        .par_iter()
        .zip(shallow.par_iter().zip(deep))
        .with_min_len(MIN_POINTS_PER_TASK)
        .map(|(normal, (&shallow, &reaches))| match normal {
            Some((centroid, _)) if shallow && !reaches => grid.find_within(*centroid).is_some(),
            Some(_) => reaches,
            None => false,
        })
        .collect()
}

/// Points sampled in each piece's box by [`FractureJoin::piece_that_continues_f`].
const PIECE_SAMPLES: usize = 2048;

/// A piece whose surface comes this close to F (model units) touches it; 0.02 is also the
/// distance of the artefact score (docs/METHOD.md §7).
pub const PIECE_TOUCH_DISTANCE: f32 = 0.02;

/// How one piece of a joined restoration relates to F.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PieceMeasure {
    /// Enclosed volume (model units³).
    pub volume: f64,
    /// Share of the piece's volume that lies beside F rather than straight over F's surface.
    pub sideways_share: f64,
    /// Whether the piece's surface comes within [`PIECE_TOUCH_DISTANCE`] of F.
    pub touches: bool,
}

impl PieceMeasure {
    /// The piece's claim to be the missing one: the volume that lies beside F.
    pub fn score(&self) -> f64 {
        self.volume * self.sideways_share
    }
}

impl FractureJoin {
    /// Measures one closed piece (model frame) against F, from `PIECE_SAMPLES` points drawn in
    /// its box (`seed`).
    ///
    /// A point lies straight over F when the direction from its nearest point of F lies within
    /// the cone of [`SKIN_CONE_COS`] around that triangle's outward normal. Ĉ's overshoots are
    /// offsets of F's surface (slabs and sleeves), so nearly all of their volume lies straight
    /// over F; the missing piece continues F past the rims where its fracture face meets the
    /// skin and along the fracture face's relief, so a share of it lies beside F.
    pub fn measure_piece(&self, piece: &Mesh, seed: u64) -> PieceMeasure {
        let touches = piece.positions.par_iter().any(|&p| {
            let (_, _, distance) = self.fractured.closest_triangle(Vec3::from(p));
            distance <= PIECE_TOUCH_DISTANCE
        });
        let points = sample_box(piece.bbox(), PIECE_SAMPLES, seed);
        let inside = WindingNumber::new(piece).contains_batch(&points);
        let (interior, beside) = points
            .par_iter()
            .zip(&inside)
            .with_min_len(MIN_POINTS_PER_TASK)
            .filter(|(_, inside)| **inside)
            .map(|(&p, _)| {
                let (triangle, closest, distance) = self.fractured.closest_triangle(p);
                let over = distance.is_finite()
                    && (p - closest).dot(self.sides.outward(triangle)) >= SKIN_CONE_COS * distance;
                (1usize, usize::from(!over))
            })
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        PieceMeasure {
            // A void's shell (inward-facing) encloses no material.
            volume: piece.volume().max(0.0),
            sideways_share: if interior == 0 {
                0.0
            } else {
                beside as f64 / interior as f64
            },
            touches,
        }
    }

    /// The piece of a joined restoration mesh (model frame) that continues F: among the pieces
    /// that touch F (all pieces when none does), the one with the most volume beside F
    /// ([`FractureJoin::measure_piece`]); equal scores (a clean flat cut leaves little volume
    /// beside F) go to the larger piece. A mesh of one piece comes back as it is.
    ///
    /// Ĉ \ F holds a piece besides the missing one wherever Ĉ overshoots F by more than the
    /// sliver cut; such a piece can be larger than the missing one, and the networks' o_R is no
    /// guide to it: the latent fit explains F's outside by o_B, so o_R is often as high in Ĉ's
    /// overshoot as in the missing piece (measured in models/README.md, "Which piece").
    pub fn piece_that_continues_f(&self, mesh: &Mesh, seed: u64) -> Mesh {
        let pieces = mesh.components();
        if pieces.len() <= 1 {
            return mesh.clone();
        }
        let measures: Vec<PieceMeasure> = pieces
            .iter()
            .enumerate()
            .map(|(index, piece)| self.measure_piece(piece, seed ^ index as u64))
            .collect();
        let any_touches = measures.iter().any(|m| m.touches);
        let best = measures
            .iter()
            .enumerate()
            .filter(|(_, m)| m.touches || !any_touches)
            .filter(|(_, m)| m.score().is_finite() && m.volume.is_finite())
            .max_by(|(_, a), (_, b)| {
                a.score()
                    .total_cmp(&b.score())
                    .then(a.volume.total_cmp(&b.volume))
            })
            .map(|(index, _)| index);
        match best {
            Some(index) => pieces[index].clone(),
            None => largest_components(mesh, 1.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sphere of radius 0.4 cut by the plane x = 0.1 (F = the part with x < 0.1) as a closed
    /// mesh, and the sphere's occupancy as the "predicted completion" (slightly larger than F's
    /// skin, as a decoder's would be).
    fn cut_sphere() -> (Mesh, impl Fn(Vec3) -> f32) {
        let sphere = Mesh::icosphere(Vec3::ZERO, 0.4, 4);
        let cut = 0.1;
        let positions: Vec<[f32; 3]> = sphere
            .positions
            .iter()
            .map(|&[x, y, z]| if x <= cut { [x, y, z] } else { [cut, y, z] })
            .collect();
        let mesh = Mesh {
            positions,
            triangles: sphere.triangles.clone(),
        };
        let completion = |p: Vec3| if p.length() < 0.405 { 1.0 } else { 0.0 };
        (mesh, completion)
    }

    fn join_of(mesh: &Mesh, completion: &impl Fn(Vec3) -> f32) -> FractureJoin {
        let winding = Arc::new(WindingNumber::new(mesh));
        FractureJoin::new(winding, JoinConfig::default(), &mut |points: &[Vec3]| {
            (
                points.iter().map(|&p| completion(p)).collect(),
                vec![0.0; points.len()],
            )
        })
    }

    #[test]
    fn a_tilted_triangle_near_the_deep_face_stays_fracture_face() {
        let at = |x: f32| Some((Vec3::new(x, 0.0, 0.0), Vec3::Y));
        // Reaches deep; tilted beside it; tilted far away (an overshoot); skin; degenerate.
        let normals = [at(0.0), at(0.03), at(0.2), at(0.01), None];
        let shallow = [true, true, true, false, true];
        let deep = [true, false, false, false, false];
        assert_eq!(
            keep_near_deep_faces(&normals, &shallow, &deep, 0.05),
            vec![true, true, false, false, false]
        );
    }

    #[test]
    fn the_cut_face_is_fracture_face_and_the_rest_skin() {
        let (mesh, completion) = cut_sphere();
        let join = join_of(&mesh, &completion);
        let share = join.fracture_face_share();
        // Flat cap of radius √(0.4² − 0.1²) against the rest of the cut sphere's area.
        let cap = std::f32::consts::PI * (0.16 - 0.01);
        let skin = 2.0 * std::f32::consts::PI * 0.4 * 0.5;
        let expected = cap / (cap + skin);
        assert!((share - expected).abs() < 0.05, "{share} vs {expected}");
    }

    #[test]
    fn the_joined_restoration_is_the_missing_cap_without_slivers() {
        let (mesh, completion) = cut_sphere();
        let join = join_of(&mesh, &completion);
        let points = [
            Vec3::new(0.25, 0.0, 0.0),   // in the missing cap
            Vec3::new(0.11, 0.1, 0.0),   // just past the fracture face, inside Ĉ
            Vec3::new(-0.2, 0.0, 0.0),   // inside F
            Vec3::new(-0.403, 0.0, 0.0), // in Ĉ's overshoot over F's skin: a sliver
            Vec3::new(0.0, 0.0, 0.6),    // outside everything
        ];
        let complete: Vec<f32> = points.iter().map(|&p| completion(p)).collect();
        let values = join.restoration_occupancy(&points, &complete, &vec![0.0; points.len()]);
        assert!(values[0] > 0.5, "{values:?}");
        assert!(values[1] > 0.5, "{values:?}");
        assert!(values[2] < 0.5, "{values:?}");
        assert!(values[3] < 0.5, "{values:?}");
        assert!(values[4] < 0.5, "{values:?}");
        // Told that the points outside F lie outside it, the join gives the same field there.
        let outside = [points[0], points[1], points[3], points[4]];
        let told = join.restoration_occupancy_outside_f(
            &outside,
            &[complete[0], complete[1], complete[3], complete[4]],
            &[0.0; 4],
        );
        assert_eq!(told, [values[0], values[1], values[3], values[4]]);
    }

    #[test]
    fn sides_found_before_give_the_same_join_and_another_sliver_finds_them_again() {
        let (mesh, completion) = cut_sphere();
        let winding = Arc::new(WindingNumber::new(&mesh));
        let mut networks = |points: &[Vec3]| {
            (
                points.iter().map(|&p| completion(p)).collect(),
                vec![0.0; points.len()],
            )
        };
        let config = JoinConfig::default();
        let fresh = FractureJoin::new(Arc::clone(&winding), config, &mut networks);
        let sides = Arc::new(TriangleSides::new(&winding, config.sliver));
        let reused = FractureJoin::with_sides(
            Arc::clone(&winding),
            Some(Arc::clone(&sides)),
            config,
            &mut networks,
        );
        assert!(Arc::ptr_eq(&reused.sides(), &sides));
        assert_eq!(reused.fracture_face, fresh.fracture_face);
        // Sides of a sliver half as wide probe elsewhere: the join finds its own.
        let narrow = Arc::new(TriangleSides::new(&winding, 0.5 * config.sliver));
        let refound =
            FractureJoin::with_sides(winding, Some(Arc::clone(&narrow)), config, &mut networks);
        assert!(!Arc::ptr_eq(&refound.sides(), &narrow));
        assert_eq!(refound.sides.sliver(), config.sliver);
        assert_eq!(refound.fracture_face, fresh.fracture_face);
    }

    #[test]
    fn a_break_margin_confines_the_restoration_to_the_break_region() {
        let (mesh, completion) = cut_sphere();
        let winding = Arc::new(WindingNumber::new(&mesh));
        // The break network says: the restoration is at y < 0 only.
        let break_of = |p: Vec3| if p.y < 0.0 { 0.0 } else { 1.0 };
        let config = JoinConfig {
            break_margin: Some(2.2),
            ..JoinConfig::default()
        };
        let join = FractureJoin::new(winding, config, &mut |points: &[Vec3]| {
            (
                points.iter().map(|&p| completion(p)).collect(),
                points.iter().map(|&p| break_of(p)).collect(),
            )
        });
        let points = [Vec3::new(0.25, -0.1, 0.0), Vec3::new(0.25, 0.1, 0.0)];
        let complete: Vec<f32> = points.iter().map(|&p| completion(p)).collect();
        let breaks: Vec<f32> = points.iter().map(|&p| break_of(p)).collect();
        let values = join.restoration_occupancy(&points, &complete, &breaks);
        assert!(values[0] > 0.5 && values[1] < 0.5, "{values:?}");
    }

    /// An axis-aligned box mesh from `min` to `max`.
    fn box_mesh(min: Vec3, max: Vec3) -> Mesh {
        crate::geometry::mesh::tests::unit_cube().mapped(|p| min + p * (max - min))
    }

    #[test]
    fn the_piece_that_continues_f_beats_a_larger_slab_over_its_skin() {
        use crate::data::fracture::{FractureConfig, fracture_mesh};
        let (low, high) = (Vec3::new(-0.5, -0.3, -0.3), Vec3::new(0.5, 0.3, 0.3));
        let config = FractureConfig {
            resolution: 64,
            samples: 1000,
            ..FractureConfig::default()
        };
        let broken = fracture_mesh(&box_mesh(low, high), &config, 12).unwrap();
        let truth = broken.restoration.clone();
        let (r_min, r_max) = (truth.bbox().min, truth.bbox().max);
        // A slab lying on the side of the box farthest from the break, clear of it along x,
        // 5 mm over it (touching) and larger than the missing piece: Ĉ's typical overshoot.
        let gap_low = r_min.x - low.x;
        let gap_high = high.x - r_max.x;
        let (x0, x1) = if gap_low > gap_high {
            (low.x + 0.02, r_min.x - 0.05)
        } else {
            (r_max.x + 0.05, high.x - 0.02)
        };
        let above = high.y - r_max.y >= r_min.y - low.y;
        let area = (x1 - x0) * 0.54;
        let thickness = 1.5 * truth.volume() as f32 / area;
        assert!(x1 - x0 > 0.3 && thickness < 0.5, "{x0} {x1} {thickness}");
        let (y0, y1) = if above {
            (high.y + 0.005, high.y + 0.005 + thickness)
        } else {
            (low.y - 0.005 - thickness, low.y - 0.005)
        };
        let slab = box_mesh(Vec3::new(x0, y0, -0.27), Vec3::new(x1, y1, 0.27));
        // A larger blob that does not touch F at all.
        let blob = Mesh::icosphere(Vec3::new(0.0, 0.0, 2.0), 0.4, 3);
        let mut pieces = truth.clone();
        pieces.append(&slab);
        pieces.append(&blob);
        let inside_box = move |p: Vec3| f32::from(u8::from((p.cmpge(low) & p.cmple(high)).all()));
        let join = join_of(&broken.fractured, &inside_box);
        let measure = |m: &Mesh| join.measure_piece(m, 5);
        let (of_truth, of_slab, of_blob) = (measure(&truth), measure(&slab), measure(&blob));
        assert!(of_slab.volume > of_truth.volume, "{of_slab:?} {of_truth:?}");
        assert!(of_truth.touches && of_slab.touches && !of_blob.touches);
        // The slab lies straight over F's face; the piece partly beside the cut's relief.
        assert!(of_slab.sideways_share < 0.001, "{of_slab:?}");
        assert!(of_truth.sideways_share > 0.02, "{of_truth:?}");
        let kept = join.piece_that_continues_f(&pieces, 1);
        assert_eq!(kept.triangles.len(), truth.triangles.len());
        assert!((kept.volume() - truth.volume()).abs() < 1e-9);
        // A lone piece comes back as it is, touching or not.
        assert_eq!(join.piece_that_continues_f(&blob, 1), blob);
    }
}
