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
//! 109 ×1e-4 against 1.7 without it, see models/README.md), while the piece filter of the job
//! (largest piece only) already drops the overshoots away from the break.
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
    /// Per triangle: its outward unit normal (zero for a degenerate triangle).
    outward: Vec<Vec3>,
    config: JoinConfig,
    /// The skin cut's depth (finite and positive), if it cuts.
    skin_depth: Option<f32>,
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
        let defaults = JoinConfig::default();
        let positive = |v: f32, default: f32| if v.is_finite() && v > 0.0 { v } else { default };
        let config = JoinConfig {
            sliver: positive(config.sliver, defaults.sliver),
            ramp: positive(config.ramp, defaults.ramp),
            break_margin: config.break_margin.filter(|m| m.is_finite()),
            skin_depth: config.skin_depth,
        };
        let skin_depth = config
            .skin_depth
            .depth()
            .filter(|d| d.is_finite() && *d > 0.0);
        let triangles = fractured.triangles();
        // The outer side of a triangle is found by the inside test, not its winding order,
        // because users' meshes are not always consistently oriented.
        let side_step = 0.25 * config.sliver;
        let normals: Vec<Option<(Vec3, Vec3)>> = triangles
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
        let probes_at = |depth: f32| -> Vec<Vec3> {
            normals
                .iter()
                .map(|n| n.map_or(Vec3::ZERO, |(c, out)| c + depth * out))
                .collect()
        };
        let (complete, break_) = networks(&probes_at(config.sliver));
        let mut fracture_face: Vec<bool> = normals
            .iter()
            .zip(complete.iter().zip(&break_))
            .map(|(n, (&c, &b))| {
                n.is_some() && c >= 0.5 && break_gate(b, config.break_margin) >= 0.5
            })
            .collect();
        if let Some(depth) = skin_depth.filter(|&d| d > config.sliver) {
            let (deep, _) = networks(&probes_at(depth));
            for (face, &c) in fracture_face.iter_mut().zip(&deep) {
                *face &= c >= 0.5;
            }
        }
        let outward = normals
            .iter()
            .map(|n| n.map_or(Vec3::ZERO, |(_, out)| out))
            .collect();
        Self {
            fractured,
            fracture_face,
            outward,
            config,
            skin_depth,
        }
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
                if self.fractured.is_inside(p) {
                    return c.min(ramp(-distance));
                }
                let mut value = c.min(ramp(distance));
                if !self.fracture_face[triangle] {
                    value = value.min(ramp(distance - self.config.sliver));
                    if let Some(depth) = self.skin_depth {
                        let along = (p - closest).dot(self.outward[triangle]);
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

/// Points sampled in each piece's box by [`piece_with_most_restoration`].
const PIECE_SAMPLES: usize = 2048;

/// The piece of a restoration mesh that holds the most of the networks' restoration: each
/// closed piece's volume times the mean o_R (`restoration`: model-frame points in, o_R out) at
/// `PIECE_SAMPLES` points drawn inside it.
///
/// Ĉ \ F can hold pieces besides the missing one wherever Ĉ overshoots F; the break network
/// cannot place the break face exactly, but it does tell which piece is the missing one. When
/// no piece holds any o_R (a break network that predicts none), the largest piece by volume
/// is kept. A mesh of one piece comes back as it is.
pub fn piece_with_most_restoration(
    mesh: &Mesh,
    restoration: &mut dyn FnMut(&[Vec3]) -> Vec<f32>,
    seed: u64,
) -> Mesh {
    let pieces = mesh.components();
    if pieces.len() <= 1 {
        return mesh.clone();
    }
    let mut best: Option<(f64, f64, usize)> = None;
    for (index, piece) in pieces.iter().enumerate() {
        let bounds = piece.bbox();
        let points = sample_box(bounds, PIECE_SAMPLES, seed ^ index as u64);
        let inside_flags = WindingNumber::new(piece).contains_batch(&points);
        let inside: Vec<Vec3> = points
            .iter()
            .zip(&inside_flags)
            .filter(|(_, inside)| **inside)
            .map(|(p, _)| *p)
            .collect();
        let extent = bounds.extent().as_dvec3();
        let volume = extent.x * extent.y * extent.z * inside.len() as f64 / PIECE_SAMPLES as f64;
        let mass = if inside.is_empty() {
            0.0
        } else {
            let values = restoration(&inside);
            volume * values.iter().map(|&v| f64::from(v)).sum::<f64>() / inside.len() as f64
        };
        let better = best.is_none_or(|(best_mass, best_volume, _)| {
            mass > best_mass || (mass == best_mass && volume > best_volume)
        });
        if better && mass.is_finite() {
            best = Some((mass, volume, index));
        }
    }
    match best {
        Some((mass, _, index)) if mass > 0.0 => pieces[index].clone(),
        _ => largest_components(mesh, 1.0),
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

    #[test]
    fn the_piece_the_break_network_points_at_is_kept() {
        let mut two = Mesh::icosphere(Vec3::new(-0.3, 0.0, 0.0), 0.2, 2);
        two.append(&Mesh::icosphere(Vec3::new(0.3, 0.0, 0.0), 0.1, 2));
        // The smaller piece, at x > 0, is where the networks put the restoration.
        let kept = piece_with_most_restoration(
            &two,
            &mut |points: &[Vec3]| {
                points
                    .iter()
                    .map(|p| f32::from(u8::from(p.x > 0.0)))
                    .collect()
            },
            1,
        );
        assert!(kept.bbox().center().x > 0.2, "{:?}", kept.bbox());
        // No restoration anywhere: the larger piece.
        let kept =
            piece_with_most_restoration(&two, &mut |points: &[Vec3]| vec![0.0; points.len()], 1);
        assert!(kept.bbox().center().x < -0.2, "{:?}", kept.bbox());
    }
}
