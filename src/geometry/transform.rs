//! The similarity transform between the caller's frame and the model's normalised frame.
//!
//! Convention (METHOD.md §1, **ours**): computable from the fractured part F alone. The caller's up
//! axis is rotated onto +Y, then F's bounding box is centred at the origin and scaled so its longest
//! side is [`NORMALIZED_LONGEST_SIDE`]. Training applies the same convention to its fractured
//! shapes, so a user's broken object lands where the model expects it. Every result goes back to
//! the caller through [`Similarity::to_caller`].

use glam::{Mat3, Vec3};

use super::mesh::{Aabb, Mesh};

/// Longest side of F's bounding box in the model frame.
pub const NORMALIZED_LONGEST_SIDE: f32 = 1.0;

/// Half the edge of the cube, centred at the origin of the model frame, in which the networks are
/// trained and evaluated. Larger than F's half-extent 0.5 because the complete shape may reach past
/// F's box where a large piece was removed.
pub const MODEL_DOMAIN_HALF_EXTENT: f32 = 0.7;

/// Which of the caller's axes points up. The model frame is Y-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum UpAxis {
    /// +X is up.
    X,
    /// +Y is up (the default, as in most mesh tools).
    #[default]
    Y,
    /// +Z is up (CAD tools, slicers).
    Z,
}

impl UpAxis {
    /// The axis for the C API's numbering: 0 = X, 1 = Y, 2 = Z.
    pub fn from_index(index: i64) -> Option<Self> {
        match index {
            0 => Some(Self::X),
            1 => Some(Self::Y),
            2 => Some(Self::Z),
            _ => None,
        }
    }

    /// The proper rotation (determinant +1, so orientation is kept) taking this axis onto +Y.
    pub fn rotation_to_y_up(self) -> Mat3 {
        match self {
            // (x, y, z) -> (-y, x, z): +X becomes +Y.
            Self::X => Mat3::from_cols(Vec3::Y, -Vec3::X, Vec3::Z),
            Self::Y => Mat3::IDENTITY,
            // (x, y, z) -> (x, z, -y): +Z becomes +Y.
            Self::Z => Mat3::from_cols(Vec3::X, -Vec3::Z, Vec3::Y),
        }
    }
}

/// `model = R · caller · s + t`, with a rotation R, a uniform scale s > 0 and a translation t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation from the caller's frame to the Y-up model frame.
    pub rotation: Mat3,
    /// Uniform scale factor (caller units → model units).
    pub scale: f32,
    /// Translation applied after rotation and scale.
    pub translation: Vec3,
}

impl Default for Similarity {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Similarity {
    /// The identity transform.
    pub const IDENTITY: Similarity = Similarity {
        rotation: Mat3::IDENTITY,
        scale: 1.0,
        translation: Vec3::ZERO,
    };

    /// The transform that rotates `up` onto +Y, then centres the rotated box of `points` at the
    /// origin with its longest side [`NORMALIZED_LONGEST_SIDE`]. `None` for no points or a box
    /// with no extent.
    pub fn normalizing(points: impl IntoIterator<Item = Vec3>, up: UpAxis) -> Option<Self> {
        Self::normalizing_to(points, up, NORMALIZED_LONGEST_SIDE)
    }

    /// Whether `side` can be F's longest side in a model frame ([`Similarity::normalizing_to`]):
    /// in (0, [`NORMALIZED_LONGEST_SIDE`]], so F stays inside the model domain.
    pub fn is_frame_side(side: f32) -> bool {
        side > 0.0 && side <= NORMALIZED_LONGEST_SIDE
    }

    /// As [`Similarity::normalizing`], with the box's longest side `side_target` instead (a model
    /// trained for large breaks keeps F smaller, so the missing part fits the model domain).
    pub fn normalizing_to(
        points: impl IntoIterator<Item = Vec3>,
        up: UpAxis,
        side_target: f32,
    ) -> Option<Self> {
        let rotation = up.rotation_to_y_up();
        let bbox = Aabb::from_points(points.into_iter().map(|p| rotation * p));
        let side = bbox.longest_side();
        if bbox.is_empty() || !(side > 0.0 && side.is_finite()) {
            return None;
        }
        let scale = side_target / side;
        Some(Self {
            rotation,
            scale,
            translation: -bbox.center() * scale,
        })
    }

    /// The normalising transform of a mesh (see [`Similarity::normalizing`]).
    pub fn normalizing_mesh(mesh: &Mesh, up: UpAxis) -> Option<Self> {
        Self::normalizing_mesh_to(mesh, up, NORMALIZED_LONGEST_SIDE)
    }

    /// The normalising transform of a mesh to longest side `side` (see
    /// [`Similarity::normalizing_to`]).
    pub fn normalizing_mesh_to(mesh: &Mesh, up: UpAxis, side: f32) -> Option<Self> {
        let used = mesh.triangles.iter().flatten().map(|&i| mesh.vertex(i));
        Self::normalizing_to(used, up, side)
    }

    /// Caller coordinates → model coordinates.
    pub fn to_model(&self, p: Vec3) -> Vec3 {
        self.rotation * p * self.scale + self.translation
    }

    /// Model coordinates → caller coordinates.
    pub fn to_caller(&self, q: Vec3) -> Vec3 {
        self.rotation.transpose() * ((q - self.translation) / self.scale)
    }

    /// A length in model units expressed in caller units.
    pub fn length_to_caller(&self, d: f32) -> f32 {
        d / self.scale
    }

    /// A length in caller units expressed in model units.
    pub fn length_to_model(&self, d: f32) -> f32 {
        d * self.scale
    }

    /// A mesh in caller coordinates mapped into the model frame (orientation is preserved).
    pub fn mesh_to_model(&self, mesh: &Mesh) -> Mesh {
        mesh.mapped(|p| self.to_model(p))
    }

    /// A mesh in model coordinates mapped back to the caller's frame.
    pub fn mesh_to_caller(&self, mesh: &Mesh) -> Mesh {
        mesh.mapped(|q| self.to_caller(q))
    }

    /// The transform applying `self` first, then `then`.
    pub fn then(&self, then: &Similarity) -> Similarity {
        Similarity {
            rotation: then.rotation * self.rotation,
            scale: self.scale * then.scale,
            translation: then.rotation * self.translation * then.scale + then.translation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_are_proper_and_map_up_to_y() {
        for (up, axis) in [
            (UpAxis::X, Vec3::X),
            (UpAxis::Y, Vec3::Y),
            (UpAxis::Z, Vec3::Z),
        ] {
            let r = up.rotation_to_y_up();
            assert!((r.determinant() - 1.0).abs() < 1e-6);
            assert!((r * axis - Vec3::Y).length() < 1e-6);
        }
    }

    #[test]
    fn normalizing_centres_scales_and_inverts() {
        let pts = [Vec3::new(10.0, 20.0, 30.0), Vec3::new(110.0, 40.0, 80.0)];
        for up in [UpAxis::X, UpAxis::Y, UpAxis::Z] {
            let t = Similarity::normalizing(pts, up).unwrap();
            let bbox = Aabb::from_points(pts.iter().map(|&p| t.to_model(p)));
            assert!(bbox.center().length() < 1e-5);
            assert!((bbox.longest_side() - NORMALIZED_LONGEST_SIDE).abs() < 1e-5);
            for p in pts {
                assert!((t.to_caller(t.to_model(p)) - p).length() < 1e-3);
            }
            assert!((t.length_to_caller(t.length_to_model(2.5)) - 2.5).abs() < 1e-5);
        }
        assert!(Similarity::normalizing([Vec3::ONE, Vec3::ONE], UpAxis::Y).is_none());
        let pts = [Vec3::ZERO, Vec3::new(3.0, 1.0, 2.0)];
        let half = Similarity::normalizing_to(pts, UpAxis::Y, 0.4).unwrap();
        let bbox = Aabb::from_points(pts.iter().map(|&p| half.to_model(p)));
        assert!((bbox.longest_side() - 0.4).abs() < 1e-6);
        assert!(bbox.center().length() < 1e-6);
        assert!(Similarity::normalizing([], UpAxis::Y).is_none());
    }

    #[test]
    fn composition_matches_sequential_application() {
        let a = Similarity::normalizing([Vec3::ZERO, Vec3::new(3.0, 1.0, 2.0)], UpAxis::Z).unwrap();
        let b = Similarity::normalizing([Vec3::splat(-1.0), Vec3::new(0.5, 4.0, 2.0)], UpAxis::X)
            .unwrap();
        let p = Vec3::new(0.3, -0.7, 1.9);
        assert!((a.then(&b).to_model(p) - b.to_model(a.to_model(p))).length() < 1e-5);
    }
}
