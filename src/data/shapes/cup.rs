//! Cups without handles: stemmed glasses (a bowl on a stem on a foot: wine glasses, goblets,
//! coupes) and tumblers (a bowl standing on its own bottom).
//!
//! Raw frame: height 1, base on `y = 0`, axis along Y. Everything is a solid of revolution, so
//! the field is built in the `(r, y)` half-plane: the bowl is a wall of constant thickness around
//! a revolved centre curve (a cubic Bézier for stemmed bowls, a flat bottom with a rounded corner
//! and a straight side for tumblers) whose end at the rim is rounded by the wall itself; the stem
//! is a tapered cylinder, optionally with a knop (a ball), blended into a foot disk and into the
//! bowl's bottom.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf::{self, Polyline2};
use super::{ParameterWriter, RawSolid, chance, uniform};
use crate::geometry::Aabb;

/// Height of the raw solid (the rim's top).
const HEIGHT: f32 = 1.0;
/// Segments of the sampled bowl curve.
const BOWL_SEGMENTS: usize = 40;

/// The bowl's outline family.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Bowl {
    /// Wide and round, the rim a little narrower than the belly (goblet, snifter).
    Round,
    /// Narrow and deep, closing in towards the rim (wine glass).
    Tulip,
    /// Opening outwards to the rim (coupe, cocktail glass).
    Flared,
    /// No stem: a flat bottom with a rounded corner and a straight, possibly tapered side.
    Tumbler,
}

impl Bowl {
    /// Draw ranges of a stemmed bowl, in draw order: the nominal radius, then the four shape
    /// factors of [`CupDesign::shape`]; `None` for the tumbler.
    fn stemmed_ranges(self) -> Option<[(f32, f32); 5]> {
        match self {
            Self::Round => Some([(0.2, 0.36), (0.8, 1.2), (1.0, 1.3), (0.3, 0.6), (0.75, 1.0)]),
            Self::Tulip => Some([
                (0.16, 0.28),
                (0.4, 0.8),
                (1.0, 1.25),
                (0.5, 0.9),
                (0.7, 0.9),
            ]),
            Self::Flared => Some([(0.18, 0.4), (0.3, 0.7), (0.5, 0.9), (0.3, 0.7), (1.0, 1.3)]),
            Self::Tumbler => None,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::Round => "round",
            Self::Tulip => "tulip",
            Self::Flared => "flared",
            Self::Tumbler => "tumbler",
        }
    }
}

/// Stem and foot of a stemmed glass.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StemDesign {
    /// Stem length over the height.
    height: f32,
    /// Stem radius at the bowl, as a fraction of the unit.
    radius_fraction: f32,
    /// Stem radius at the foot over that at the bowl.
    taper: f32,
    /// Foot radius over the bowl's nominal radius.
    foot_ratio: f32,
    /// Foot thickness, as a fraction of the unit.
    foot_fraction: f32,
    /// A ball on the stem: its radius over the stem's and its height along the stem (0–1).
    knop: Option<(f32, f32)>,
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct CupDesign {
    bowl: Bowl,
    /// Nominal bowl radius (raw units, height 1).
    radius: f32,
    /// Bézier shape factors of a stemmed bowl: bottom tangent length, belly radius and belly
    /// height (fractions), rim radius (over `radius`).
    shape: [f32; 4],
    wall_fraction: f32,
    /// Tumblers: the rounded corner over the wall thickness.
    corner_ratio: f32,
    stem: Option<StemDesign>,
}

impl CupDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let bowl = match uniform(rng, 0.0, 1.0) {
            u if u < 0.25 => Bowl::Tumbler,
            u if u < 0.5 => Bowl::Round,
            u if u < 0.75 => Bowl::Tulip,
            _ => Bowl::Flared,
        };
        let (radius, shape) = match bowl.stemmed_ranges() {
            Some([radius, shape @ ..]) => (
                uniform(rng, radius.0, radius.1),
                shape.map(|(lo, hi)| uniform(rng, lo, hi)),
            ),
            // Base radius and the rim over the base.
            None => (
                uniform(rng, 0.18, 0.36),
                [0.0, 0.0, 0.0, uniform(rng, 1.0, 1.45)],
            ),
        };
        let wall_fraction = uniform(rng, 0.025, 0.04);
        let corner_ratio = uniform(rng, 0.5, 2.0);
        let stem = (bowl != Bowl::Tumbler).then(|| StemDesign {
            height: uniform(rng, 0.12, 0.55),
            radius_fraction: uniform(rng, 0.015, 0.035),
            taper: uniform(rng, 1.0, 1.8),
            foot_ratio: uniform(rng, 0.6, 1.0),
            foot_fraction: uniform(rng, 0.025, 0.05),
            knop: chance(rng, 0.4).then(|| (uniform(rng, 1.6, 2.6), uniform(rng, 0.3, 0.7))),
        });
        Self {
            bowl,
            radius,
            shape,
            wall_fraction,
            corner_ratio,
            stem,
        }
    }

    pub(super) fn build(&self, unit: f32) -> Cup {
        let wall = self.wall_fraction * unit;
        let half = 0.5 * wall;
        let y_top = HEIGHT - half;
        let stem = self.stem.map(|s| {
            let foot_thickness = s.foot_fraction * unit;
            let radius_top = s.radius_fraction * unit;
            let radius_bottom = radius_top * s.taper;
            // The ball stays between the foot and the bowl, so it never moves the box.
            let knop = s.knop.map(|(ratio, at)| {
                let y = foot_thickness + at * s.height;
                let stem_there = radius_bottom + (radius_top - radius_bottom) * at;
                let room = 0.8 * at.min(1.0 - at) * s.height;
                (y, (ratio * stem_there).min(room).max(stem_there))
            });
            let knop_radius = knop.map_or(0.0, |(_, r)| r);
            let foot_radius = (s.foot_ratio * self.radius)
                .max(3.0 * radius_bottom)
                .max(knop_radius + 0.02 * unit);
            Stem {
                bottom: 0.5 * foot_thickness,
                top: foot_thickness + s.height,
                radius_bottom,
                radius_top,
                blend: 0.6 * radius_top,
                knop,
                foot_radius,
                foot_thickness,
                foot_rounding: 0.45 * foot_thickness,
            }
        });
        let centre = match &stem {
            Some(stem) => {
                let [tangent, belly, belly_height, rim] = self.shape;
                let (y_b, r) = (stem.top, self.radius);
                let h = y_top - y_b;
                sdf::cubic_bezier(
                    Vec2::new(0.0, y_b),
                    Vec2::new(tangent * r, y_b),
                    Vec2::new(belly * r, y_b + belly_height * h),
                    Vec2::new(rim * r, y_top),
                    BOWL_SEGMENTS,
                )
            }
            None => {
                let base = self.radius - half;
                let corner = (self.corner_ratio * wall).min(0.5 * base);
                let rim = self.radius * self.shape[3] - half;
                let mut points = vec![Vec2::new(0.0, half)];
                // The corner turns until its tangent runs along the side, so the wall bends
                // without a kink.
                let side = (y_top - half - corner).atan2(rim - base);
                points.extend(sdf::arc(
                    Vec2::new(base - corner, half + corner),
                    corner,
                    -std::f32::consts::FRAC_PI_2,
                    side - std::f32::consts::FRAC_PI_2,
                    8,
                ));
                points.push(Vec2::new(rim, y_top));
                points
            }
        };
        let radius_max = centre.iter().fold(0.0f32, |m, p| m.max(p.x)) + half;
        Cup {
            design: self.clone(),
            wall,
            centre: Polyline2::new(centre),
            radius_max,
            stem,
        }
    }
}

/// Stem and foot, built.
#[derive(Debug, Clone)]
struct Stem {
    /// Bottom of the stem's cylinder (inside the foot).
    bottom: f32,
    /// Top of the stem: the bowl's centre curve starts here on the axis.
    top: f32,
    radius_bottom: f32,
    radius_top: f32,
    /// Smooth-union radius of the stem's joins with the foot, the knop and the bowl.
    blend: f32,
    /// Height and radius of the knop.
    knop: Option<(f32, f32)>,
    foot_radius: f32,
    foot_thickness: f32,
    foot_rounding: f32,
}

impl Stem {
    /// Signed distance of stem, knop and foot at `p`, relative to the raw frame.
    fn signed_distance(&self, p: Vec3) -> f32 {
        let half_height = 0.5 * (self.top - self.bottom);
        let axis_centre = Vec3::new(0.0, 0.5 * (self.top + self.bottom), 0.0);
        let mut stem = sdf::tapered_cylinder_y(
            p - axis_centre,
            half_height,
            self.radius_bottom,
            self.radius_top,
        );
        if let Some((y, radius)) = self.knop {
            stem = sdf::smooth_union(
                stem,
                sdf::sphere(p - Vec3::new(0.0, y, 0.0), radius),
                self.blend,
            );
        }
        let half_foot = 0.5 * self.foot_thickness;
        let foot = sdf::rounded_cylinder_y(
            p - Vec3::new(0.0, half_foot, 0.0),
            self.foot_radius,
            half_foot,
            self.foot_rounding,
        );
        sdf::smooth_union(stem, foot, self.blend)
    }
}

/// A built cup.
#[derive(Debug, Clone)]
pub(super) struct Cup {
    design: CupDesign,
    wall: f32,
    /// Centre curve of the bowl's wall in `(r, y)`, from the axis to the rim.
    centre: Polyline2,
    radius_max: f32,
    stem: Option<Stem>,
}

impl RawSolid for Cup {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let q = Vec2::new(Vec2::new(p.x, p.z).length(), p.y);
        let bowl = self.centre.distance(q) - 0.5 * self.wall;
        match &self.stem {
            None => bowl,
            Some(stem) => sdf::smooth_union(bowl, stem.signed_distance(p), stem.blend),
        }
    }

    fn raw_bounds(&self) -> Aabb {
        // The blends lie around the stem, well inside the foot's and the bowl's extents.
        let r = self
            .stem
            .as_ref()
            .map_or(self.radius_max, |s| self.radius_max.max(s.foot_radius));
        Aabb::new(Vec3::new(-r, 0.0, -r), Vec3::new(r, HEIGHT, r))
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.variant("bowl", d.bowl.name());
        out.length("height", HEIGHT);
        out.length("bowl_radius", d.radius);
        out.length("max_radius", self.radius_max);
        out.length("wall_thickness", self.wall);
        match d.bowl {
            Bowl::Tumbler => out.number("rim_over_base", d.shape[3]),
            _ => {
                out.number("bowl_bottom_tangent", d.shape[0]);
                out.number("bowl_belly", d.shape[1]);
                out.number("bowl_belly_height", d.shape[2]);
                out.number("bowl_rim", d.shape[3]);
            }
        }
        match &self.stem {
            None => out.variant("stem", "none"),
            Some(s) => {
                out.variant("stem", if s.knop.is_some() { "knop" } else { "plain" });
                out.length("stem_height", s.top - s.foot_thickness);
                out.length("stem_radius_top", s.radius_top);
                out.length("stem_radius_bottom", s.radius_bottom);
                out.length("foot_radius", s.foot_radius);
                out.length("foot_thickness", s.foot_thickness);
                if let Some((y, r)) = s.knop {
                    out.length("knop_height", y);
                    out.length("knop_radius", r);
                }
            }
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let points = self.centre.points();
        let on_wall = points[points.len() / 2];
        let (bottom, top) = (points[0].y, points[points.len() - 1].y);
        let mut probes = super::Probes {
            inside: vec![
                Vec3::new(on_wall.x, on_wall.y, 0.0),
                Vec3::new(0.0, on_wall.y, -on_wall.x),
                Vec3::new(0.0, bottom, 0.0),
            ],
            outside: vec![
                // In the bowl's cavity, on the axis.
                Vec3::new(0.0, 0.5 * (bottom + top), 0.0),
                Vec3::new(0.0, HEIGHT + 0.05, 0.0),
                Vec3::new(0.0, -0.02, 0.0),
            ],
        };
        if let Some(s) = &self.stem {
            probes
                .inside
                .push(Vec3::new(0.0, 0.5 * (s.foot_thickness + s.top), 0.0));
            probes
                .inside
                .push(Vec3::new(0.5 * s.foot_radius, 0.5 * s.foot_thickness, 0.0));
            probes
                .outside
                .push(Vec3::new(s.foot_radius + 0.03, 0.5 * s.foot_thickness, 0.0));
        }
        probes
    }
}
