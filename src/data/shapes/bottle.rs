//! Bottles: a hollow wall of constant thickness around a revolved centre curve (base, body,
//! shoulder, neck), open at the top, with a bead at the lip; round or squarish body, flat base
//! or a punt.
//!
//! Raw frame: height about 1, base on `y = 0`, axis along Y. The wall is every point within half
//! the wall thickness of the centre curve in the `(r, y)` half-plane, so the lip is rounded and
//! the solid is one piece with an opening at the neck by construction. A squarish body replaces
//! `r` by a rounded-square "radius" below the shoulder, blended back to round towards the neck.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf::{self, Polyline2};
use super::{ParameterWriter, RawSolid, chance, uniform};
use crate::geometry::Aabb;

const HEIGHT: f32 = 1.0;

/// Body cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BodySection {
    Round,
    /// Rounded square; `corner` is the corner radius over the body radius.
    Squarish {
        corner: f32,
    },
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct BottleDesign {
    radius: f32,
    body_height: f32,
    shoulder_height: f32,
    shoulder_low: f32,
    shoulder_high: f32,
    neck_ratio: f32,
    body_taper: f32,
    wall_fraction: f32,
    base_corner: f32,
    bead_ratio: f32,
    lip_drop: f32,
    section: BodySection,
    punt: Option<(f32, f32)>,
}

impl BottleDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let mut body_height = uniform(rng, 0.35, 0.6);
        let mut shoulder_height = uniform(rng, 0.1, 0.25);
        // Leave at least a short neck.
        let room = 0.82 / (body_height + shoulder_height);
        if room < 1.0 {
            body_height *= room;
            shoulder_height *= room;
        }
        let section = if chance(rng, 0.5) {
            BodySection::Round
        } else {
            BodySection::Squarish {
                corner: uniform(rng, 0.25, 0.6),
            }
        };
        let punt = chance(rng, 0.5).then(|| (uniform(rng, 0.03, 0.09), uniform(rng, 0.35, 0.7)));
        Self {
            radius: uniform(rng, 0.13, 0.25),
            body_height,
            shoulder_height,
            shoulder_low: uniform(rng, 0.1, 0.9),
            shoulder_high: uniform(rng, 0.1, 0.9),
            neck_ratio: uniform(rng, 0.22, 0.5),
            body_taper: uniform(rng, -0.1, 0.1),
            wall_fraction: uniform(rng, 0.024, 0.04),
            base_corner: uniform(rng, 0.5, 2.5),
            bead_ratio: uniform(rng, 0.7, 1.3),
            lip_drop: uniform(rng, 0.0, 1.5),
            section,
            punt,
        }
    }

    pub(super) fn build(&self, unit: f32) -> Bottle {
        let wall = self.wall_fraction * unit;
        let half = 0.5 * wall;
        let opening_min = 0.025 * unit;
        let base_c = self.radius - half;
        let top_c = base_c * (1.0 + self.body_taper);
        let neck_c = (self.neck_ratio * self.radius - half)
            .max(opening_min + half)
            .min(top_c.min(base_c) - wall);
        let y_s = self.body_height;
        let hs = self.shoulder_height;
        let y_n = y_s + hs;
        let y_top = HEIGHT - half;
        let corner = (self.base_corner * wall).min(0.5 * base_c).min(0.4 * y_s);

        let mut centre: Vec<Vec2> = Vec::new();
        let punt = self
            .punt
            .map(|(height, share)| (height.min(0.4 * y_s), share * (base_c - corner)));
        match punt {
            Some((height, radius)) => centre.extend(sdf::cubic_bezier(
                Vec2::new(0.0, half + height),
                Vec2::new(0.5 * radius, half + height),
                Vec2::new(0.5 * radius, half),
                Vec2::new(radius, half),
                10,
            )),
            None => centre.push(Vec2::new(0.0, half)),
        }
        let corner_centre = Vec2::new(base_c - corner, half + corner);
        centre.extend(sdf::arc(
            corner_centre,
            corner,
            -std::f32::consts::FRAC_PI_2,
            0.0,
            8,
        ));
        centre.push(Vec2::new(top_c, y_s));
        centre.extend(sdf::cubic_bezier(
            Vec2::new(top_c, y_s),
            Vec2::new(top_c, y_s + self.shoulder_low * hs),
            Vec2::new(neck_c, y_n - self.shoulder_high * hs),
            Vec2::new(neck_c, y_n),
            20,
        ));
        centre.push(Vec2::new(neck_c, y_top));
        let centre = Polyline2::new(centre);

        let bead_radius = self.bead_ratio * wall;
        // The bead sits on the outside of the lip and never narrows the opening.
        let bead = Vec2::new(
            neck_c - 0.3 * wall + bead_radius,
            y_top - self.lip_drop * wall,
        );

        let (lo, hi) = centre.bounds();
        let radius_max = (hi.x + half).max(bead.x + bead_radius);
        let top = (hi.y + half).max(bead.y + bead_radius);
        debug_assert!(lo.y - half >= -1e-6);

        let squarish = match self.section {
            BodySection::Round => None,
            BodySection::Squarish { corner } => {
                let body_min = base_c.min(top_c) + half;
                let fade_start = y_s - 0.4 * hs;
                // ρ_sq ≥ ρ/√2, so inside the solid ρ − ρ_sq ≤ (√2 − 1)·radius_max: clamping the
                // difference there changes nothing but bounds the Y-derivative of the blend.
                let clamp = (std::f32::consts::SQRT_2 - 1.0) * radius_max * 1.02;
                let steepest = 1.5 / (y_n - fade_start);
                let c = steepest * clamp;
                Some(Squarish {
                    inner_half: body_min * (1.0 - corner),
                    fade_start,
                    fade_end: y_n,
                    clamp,
                    inverse_lipschitz: 2.0 / (c + (c * c + 4.0).sqrt()),
                })
            }
        };
        Bottle {
            design: self.clone(),
            wall,
            centre,
            bead,
            bead_radius,
            radius_max,
            top,
            neck_c,
            base_c,
            top_c,
            corner,
            punt,
            squarish,
        }
    }
}

/// The rounded-square radius of a squarish body and its fade back to round.
#[derive(Debug, Clone)]
struct Squarish {
    inner_half: f32,
    fade_start: f32,
    fade_end: f32,
    clamp: f32,
    inverse_lipschitz: f32,
}

impl Squarish {
    /// Effective radius: the rounded-square radius below the shoulder, the true radius at the
    /// neck. Equals |x| on the X axis and |z| on the Z axis, and is never below either.
    fn radius(&self, p: Vec3, round: f32) -> f32 {
        let w = 1.0 - sdf::smoothstep(self.fade_start, self.fade_end, p.y);
        if w <= 0.0 {
            return round;
        }
        let square =
            sdf::rectangle(Vec2::new(p.x, p.z), Vec2::splat(self.inner_half)) + self.inner_half;
        round + w * (square - round).clamp(-self.clamp, 0.0)
    }
}

/// A built bottle in its raw frame.
#[derive(Debug, Clone)]
pub(super) struct Bottle {
    design: BottleDesign,
    wall: f32,
    centre: Polyline2,
    bead: Vec2,
    bead_radius: f32,
    radius_max: f32,
    top: f32,
    neck_c: f32,
    base_c: f32,
    top_c: f32,
    corner: f32,
    punt: Option<(f32, f32)>,
    squarish: Option<Squarish>,
}

impl Bottle {
    /// Signed distance of the profile in the `(r, y)` half-plane.
    fn profile(&self, q: Vec2) -> f32 {
        let wall = self.centre.distance(q) - 0.5 * self.wall;
        wall.min(sdf::circle(q - self.bead, self.bead_radius))
    }
}

impl RawSolid for Bottle {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let round = Vec2::new(p.x, p.z).length();
        match &self.squarish {
            None => self.profile(Vec2::new(round, p.y)),
            Some(s) => self.profile(Vec2::new(s.radius(p, round), p.y)) * s.inverse_lipschitz,
        }
    }

    fn raw_bounds(&self) -> Aabb {
        let r = self.radius_max;
        Aabb::new(Vec3::new(-r, 0.0, -r), Vec3::new(r, self.top, r))
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.length("height", self.top);
        out.length("body_radius", self.base_c + 0.5 * self.wall);
        out.length("body_top_radius", self.top_c + 0.5 * self.wall);
        out.number("body_taper", d.body_taper);
        out.length("body_height", d.body_height);
        out.length("shoulder_height", d.shoulder_height);
        out.number("shoulder_low_tension", d.shoulder_low);
        out.number("shoulder_high_tension", d.shoulder_high);
        out.length("neck_radius", self.neck_c + 0.5 * self.wall);
        out.length("neck_length", HEIGHT - d.body_height - d.shoulder_height);
        out.length("wall_thickness", self.wall);
        out.length("base_corner_radius", self.corner);
        out.length("lip_bead_radius", self.bead_radius);
        out.length("lip_drop", d.lip_drop * self.wall);
        match d.section {
            BodySection::Round => out.variant("body_section", "round"),
            BodySection::Squarish { corner } => {
                out.variant("body_section", "squarish");
                out.number("body_corner_ratio", corner);
            }
        }
        match self.punt {
            None => out.variant("base", "flat"),
            Some((height, radius)) => {
                out.variant("base", "punt");
                out.length("punt_height", height);
                out.length("punt_radius", radius);
            }
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let half = 0.5 * self.wall;
        let d = &self.design;
        let y_side = 0.5 * (half + self.corner + d.body_height);
        let t = (y_side - half - self.corner) / (d.body_height - half - self.corner);
        let side = self.base_c + (self.top_c - self.base_c) * t;
        let (punt_height, punt_radius) = self.punt.unwrap_or((0.0, 0.0));
        let ring = 0.5 * (punt_radius + self.base_c - self.corner);
        let floor = self.wall + punt_height;
        let y_n = d.body_height + d.shoulder_height;
        super::Probes {
            inside: vec![
                Vec3::new(side, y_side, 0.0),
                Vec3::new(0.0, y_side, -side),
                Vec3::new(ring, half, 0.0),
                Vec3::new(0.0, y_n + 0.5 * (HEIGHT - y_n), self.neck_c),
            ],
            outside: vec![
                Vec3::new(0.0, 0.5 * (floor + d.body_height), 0.0),
                Vec3::new(0.0, 0.5 * (y_n + HEIGHT), 0.0),
                Vec3::new(0.0, self.top + 0.05, 0.0),
                Vec3::new(self.radius_max + 0.05, y_side, 0.0),
            ],
        }
    }
}
