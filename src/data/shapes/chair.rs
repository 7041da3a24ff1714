//! Chairs: a seat on four splayed, tapered legs, a tilted back (solid panel, vertical slats or
//! horizontal slats between two posts) and optional arms.
//!
//! Raw frame: floor at `y = 0`, the seat centred over the origin, front towards −Z, the back
//! towards +Z. Legs are sheared, tapered prisms with horizontal sections, so their feet are flat
//! on the floor; the shear and taper make their field L-Lipschitz with a known L that we divide
//! by. The back is built in its own frame, rotated about X by the tilt. Only the legs blend into
//! the seat (below it, away from the box's extremes); everything else is a plain union of
//! overlapping parts.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf::{self, Placement};
use super::{ParameterWriter, RawSolid, chance, uniform};
use crate::geometry::Aabb;

/// Leg cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LegSection {
    Square,
    Round,
}

/// Style of the back.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BackStyle {
    Solid,
    VerticalSlats { count: usize },
    HorizontalSlats { count: usize },
}

/// Arms: rests on front supports, reaching back into the back.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ArmsDesign {
    height: f32,
    width_fraction: f32,
    thickness_fraction: f32,
    front_inset: f32,
    support_fraction: f32,
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct ChairDesign {
    seat_width: f32,
    seat_depth: f32,
    seat_fraction: f32,
    seat_height: f32,
    seat_rounding: f32,
    leg_section: LegSection,
    leg_fraction: f32,
    splay: f32,
    taper: f32,
    leg_inset: f32,
    back_height: f32,
    tilt: f32,
    back_fraction: f32,
    back_style: BackStyle,
    post_fraction: f32,
    rail_fraction: f32,
    back_inset: f32,
    arms: Option<ArmsDesign>,
}

impl ChairDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let back_style = match uniform(rng, 0.0, 3.0) as usize {
            0 => BackStyle::Solid,
            1 => BackStyle::VerticalSlats {
                count: 2 + (uniform(rng, 0.0, 4.0) as usize).min(3),
            },
            _ => BackStyle::HorizontalSlats {
                count: 2 + (uniform(rng, 0.0, 3.0) as usize).min(2),
            },
        };
        let arms = chance(rng, 0.35).then(|| ArmsDesign {
            height: uniform(rng, 0.17, 0.26),
            width_fraction: uniform(rng, 0.035, 0.06),
            thickness_fraction: uniform(rng, 0.025, 0.045),
            front_inset: uniform(rng, 0.02, 0.08),
            support_fraction: uniform(rng, 0.028, 0.05),
        });
        Self {
            seat_width: uniform(rng, 0.38, 0.56),
            seat_depth: uniform(rng, 0.36, 0.52),
            seat_fraction: uniform(rng, 0.03, 0.07),
            seat_height: uniform(rng, 0.38, 0.52),
            seat_rounding: uniform(rng, 0.15, 0.9),
            leg_section: if chance(rng, 0.5) {
                LegSection::Square
            } else {
                LegSection::Round
            },
            leg_fraction: uniform(rng, 0.028, 0.055),
            splay: uniform(rng, 0.0, 0.12),
            taper: uniform(rng, 0.65, 1.0),
            leg_inset: uniform(rng, 0.005, 0.04),
            back_height: uniform(rng, 0.3, 0.55),
            tilt: uniform(rng, 0.0, 16.0).to_radians(),
            back_fraction: uniform(rng, 0.025, 0.05),
            back_style,
            post_fraction: uniform(rng, 0.03, 0.06),
            rail_fraction: uniform(rng, 0.04, 0.09),
            back_inset: uniform(rng, 0.0, 0.03),
            arms,
        }
    }

    pub(super) fn build(&self, unit: f32) -> Chair {
        let w = self.seat_width;
        let d = self.seat_depth;
        let seat_thickness = self.seat_fraction * unit;
        let seat_top = self.seat_height;
        let seat_half = Vec3::new(0.5 * w, 0.5 * seat_thickness, 0.5 * d);
        let seat_centre = Vec3::new(0.0, seat_top - seat_half.y, 0.0);
        let seat_rounding = self.seat_rounding * seat_half.y;

        let legs = self.build_legs(unit, seat_centre.y, seat_half);

        let back_thickness = self.back_fraction * unit;
        let arm_height = self.arms.map_or(0.0, |a| a.height);
        let back_height = self.back_height.max(arm_height + 0.06);
        let back_origin = Vec3::new(
            0.0,
            seat_top,
            0.5 * d - 0.5 * back_thickness - self.back_inset,
        );
        let back_frame = Placement::rotated_x(back_origin, self.tilt);
        let back = self.build_back(unit, w, seat_half.y, back_height, back_thickness);
        let arms = self.arms.map(|a| {
            let width = a.width_fraction * unit;
            let thickness = a.thickness_fraction * unit;
            let support = a.support_fraction * unit;
            let rest_top = seat_top + a.height;
            let rest_mid = rest_top - 0.5 * thickness;
            // The back's mid-plane at the rest's height, plus a quarter of the back's thickness,
            // so the rest runs into the back.
            let rear =
                back_origin.z + (rest_mid - seat_top) * self.tilt.tan() + 0.25 * back_thickness;
            let front = -0.5 * d + a.front_inset;
            let x = 0.5 * w - 0.5 * width;
            let rest = Part::new(
                Vec3::new(x, rest_mid, 0.5 * (front + rear)),
                Vec3::new(0.5 * width, 0.5 * thickness, 0.5 * (rear - front)),
                0.4 * 0.5 * thickness.min(width),
            );
            let support_bottom = seat_top - seat_half.y;
            let support_centre_z = front + 0.5 * support.max(width);
            let post = Part::new(
                Vec3::new(x, 0.5 * (support_bottom + rest_mid), support_centre_z),
                Vec3::new(
                    0.5 * width.min(support),
                    0.5 * (rest_mid - support_bottom),
                    0.5 * support,
                ),
                0.3 * 0.5 * width.min(support),
            );
            Arms { rest, post }
        });
        Chair {
            design: self.clone(),
            seat_centre,
            seat_half,
            seat_rounding,
            legs,
            back_frame,
            back,
            back_height,
            back_thickness,
            arms,
        }
    }

    fn build_legs(&self, unit: f32, top_y: f32, seat_half: Vec3) -> Legs {
        let half_top = 0.5 * self.leg_fraction * unit;
        // Even a tapered foot stays resolvable.
        let half_bottom = (half_top * self.taper).max(0.012 * unit).min(half_top);
        let blend = 0.6 * half_top;
        // The leg's top stays more than a blend radius inside the seat's outline, so the blend
        // cannot bulge past the seat's sides.
        let inset = self.leg_inset.max(blend + 0.005);
        let top = Vec2::new(
            seat_half.x - inset - half_top,
            seat_half.z - inset - half_top,
        );
        let foot = top + Vec2::splat(self.splay * top_y);
        let shear = (foot - top).length() / top_y;
        let growth = (half_top - half_bottom) / top_y
            * match self.leg_section {
                LegSection::Square => std::f32::consts::SQRT_2,
                LegSection::Round => 1.0,
            };
        Legs {
            section: self.leg_section,
            top,
            foot,
            half_top,
            half_bottom,
            top_y,
            inverse_lipschitz: 1.0 / (1.0 + (shear + growth).powi(2)).sqrt(),
            blend,
            inset,
        }
    }

    fn build_back(
        &self,
        unit: f32,
        width: f32,
        seat_half_height: f32,
        height: f32,
        thickness: f32,
    ) -> Back {
        let bottom = -seat_half_height;
        let half_width = 0.5 * width;
        let panel_rounding = 0.4 * 0.5 * thickness;
        let full = |y0: f32, y1: f32, half_w: f32, x: f32, depth: f32, rounding: f32| {
            Part::new(
                Vec3::new(x, 0.5 * (y0 + y1), 0.0),
                Vec3::new(half_w, 0.5 * (y1 - y0), 0.5 * depth),
                rounding,
            )
        };
        let mut parts = Vec::new();
        let post_width = self.post_fraction * unit;
        let rail = self.rail_fraction * unit;
        match self.back_style {
            BackStyle::Solid => parts.push(full(
                bottom,
                height,
                half_width,
                0.0,
                thickness,
                panel_rounding,
            )),
            BackStyle::VerticalSlats { count } | BackStyle::HorizontalSlats { count } => {
                let post_x = half_width - 0.5 * post_width;
                for x in [post_x, -post_x] {
                    parts.push(full(
                        bottom,
                        height,
                        0.5 * post_width,
                        x,
                        thickness,
                        panel_rounding,
                    ));
                }
                parts.push(full(
                    height - rail,
                    height,
                    half_width,
                    0.0,
                    thickness,
                    panel_rounding,
                ));
                let opening = width - 2.0 * post_width;
                let slat_depth = (0.7 * thickness).max(0.022 * unit);
                let slat_rounding = 0.3 * 0.5 * slat_depth;
                if let BackStyle::VerticalSlats { .. } = self.back_style {
                    // Slats and gaps both stay resolvable: fewer slats when the opening is small.
                    let min_slat = 0.025 * unit;
                    let min_gap = 0.025 * unit;
                    let fit = ((opening - min_gap) / (min_slat + min_gap))
                        .floor()
                        .max(1.0) as usize;
                    let n = count.min(fit);
                    let pitch = opening / n as f32;
                    let slat = (0.45 * pitch)
                        .max(min_slat)
                        .min(pitch - min_gap)
                        .max(min_slat);
                    for i in 0..n {
                        let x = -0.5 * opening + (i as f32 + 0.5) * pitch;
                        parts.push(full(
                            bottom,
                            height - 0.5 * rail,
                            0.5 * slat,
                            x,
                            slat_depth,
                            slat_rounding,
                        ));
                    }
                } else {
                    let slat = (0.6 * rail).max(0.025 * unit);
                    let low = 0.15 * height;
                    let high = height - rail;
                    let n = count.min((((high - low) / (2.0 * slat)).floor() as usize).max(1));
                    let span = opening + post_width;
                    for i in 0..n {
                        let y = low + (high - low) * i as f32 / n as f32;
                        parts.push(full(
                            y,
                            y + slat,
                            0.5 * span,
                            0.0,
                            slat_depth,
                            slat_rounding,
                        ));
                    }
                }
            }
        }
        Back { parts }
    }
}

/// A rounded box at a centre, with half extents (rounding included) and rounding radius.
#[derive(Debug, Clone, Copy)]
struct Part {
    centre: Vec3,
    half: Vec3,
    rounding: f32,
}

impl Part {
    fn new(centre: Vec3, half: Vec3, rounding: f32) -> Self {
        Self {
            centre,
            half,
            rounding: rounding.clamp(0.0, half.min_element()),
        }
    }

    fn signed_distance(&self, p: Vec3) -> f32 {
        sdf::rounded_cuboid(p - self.centre, self.half, self.rounding)
    }

    /// The inner box (without the rounding), for exact rotated bounds.
    fn inner(&self) -> Aabb {
        let inner = self.half - Vec3::splat(self.rounding);
        Aabb::new(self.centre - inner, self.centre + inner)
    }
}

/// Four legs, symmetric about both vertical planes; the first in the +X +Z quadrant.
#[derive(Debug, Clone)]
struct Legs {
    section: LegSection,
    top: Vec2,
    foot: Vec2,
    half_top: f32,
    half_bottom: f32,
    top_y: f32,
    inverse_lipschitz: f32,
    blend: f32,
    inset: f32,
}

impl Legs {
    /// Centre and half width of a leg's section at height `y` (clamped to the leg).
    fn section_at(&self, y: f32) -> (Vec2, f32) {
        let t = (y / self.top_y).clamp(0.0, 1.0);
        (
            self.foot + (self.top - self.foot) * t,
            self.half_bottom + (self.half_top - self.half_bottom) * t,
        )
    }

    fn signed_distance(&self, p: Vec3) -> f32 {
        let (centre, half) = self.section_at(p.y);
        let q = Vec2::new(p.x.abs(), p.z.abs()) - centre;
        let section = match self.section {
            LegSection::Square => sdf::rounded_rectangle(q, Vec2::splat(half), 0.2 * half),
            LegSection::Round => sdf::circle(q, half),
        };
        let half_height = 0.5 * self.top_y;
        (section * self.inverse_lipschitz).max((p.y - half_height).abs() - half_height)
    }

    /// Box of the four legs between heights `y0` and `y1`: a sheared, linearly tapered prism
    /// lies within the hull of its end sections.
    fn bounds_between(&self, y0: f32, y1: f32) -> Aabb {
        let ends = [y0, y1].map(|y| self.section_at(y));
        let reach = ends
            .iter()
            .fold(Vec2::ZERO, |m, (c, h)| m.max(*c + Vec2::splat(*h)));
        let (lo, hi) = (y0.max(0.0), y1.min(self.top_y));
        Aabb::new(
            Vec3::new(-reach.x, lo, -reach.y),
            Vec3::new(reach.x, hi, reach.y),
        )
    }
}

/// The back's parts in its own (tilted) frame.
#[derive(Debug, Clone)]
struct Back {
    parts: Vec<Part>,
}

/// One arm per side (the second mirrored across the YZ plane).
#[derive(Debug, Clone)]
struct Arms {
    rest: Part,
    post: Part,
}

/// A built chair in its raw frame.
#[derive(Debug, Clone)]
pub(super) struct Chair {
    design: ChairDesign,
    seat_centre: Vec3,
    seat_half: Vec3,
    seat_rounding: f32,
    legs: Legs,
    back_frame: Placement,
    back: Back,
    back_height: f32,
    back_thickness: f32,
    arms: Option<Arms>,
}

impl Chair {
    fn seat_bounds(&self) -> Aabb {
        Aabb::new(
            self.seat_centre - self.seat_half,
            self.seat_centre + self.seat_half,
        )
    }
}

impl RawSolid for Chair {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let seat = sdf::rounded_cuboid(p - self.seat_centre, self.seat_half, self.seat_rounding);
        let mut d = sdf::smooth_union(seat, self.legs.signed_distance(p), self.legs.blend);
        let local = self.back_frame.to_local(p);
        for part in &self.back.parts {
            d = d.min(part.signed_distance(local));
        }
        if let Some(arms) = &self.arms {
            let folded = Vec3::new(p.x.abs(), p.y, p.z);
            d = d
                .min(arms.rest.signed_distance(folded))
                .min(arms.post.signed_distance(folded));
        }
        d
    }

    fn raw_bounds(&self) -> Aabb {
        let seat = self.seat_bounds();
        let legs = self.legs.bounds_between(0.0, self.legs.top_y);
        // Only the legs' top part lies within a blend radius of the seat.
        let k = self.legs.blend;
        let near = self
            .legs
            .bounds_between(seat.min.y - 2.0 * k, self.legs.top_y);
        let mut b = seat
            .union(legs)
            .union(sdf::smooth_union_bounds(seat, near, k));
        for part in &self.back.parts {
            b = b.union(self.back_frame.box_bounds(part.inner(), part.rounding));
        }
        if let Some(arms) = &self.arms {
            for part in [arms.rest, arms.post] {
                let one = Aabb::new(part.centre - part.half, part.centre + part.half);
                let mirrored = Aabb::new(
                    Vec3::new(-one.max.x, one.min.y, one.min.z),
                    Vec3::new(-one.min.x, one.max.y, one.max.z),
                );
                b = b.union(one).union(mirrored);
            }
        }
        b
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.length("seat_width", 2.0 * self.seat_half.x);
        out.length("seat_depth", 2.0 * self.seat_half.z);
        out.length("seat_thickness", 2.0 * self.seat_half.y);
        out.length("seat_height", d.seat_height);
        out.length("seat_rounding", self.seat_rounding);
        out.variant(
            "leg_section",
            if d.leg_section == LegSection::Square {
                "square"
            } else {
                "round"
            },
        );
        out.length("leg_thickness_top", 2.0 * self.legs.half_top);
        out.length("leg_thickness_bottom", 2.0 * self.legs.half_bottom);
        out.number("leg_taper", self.legs.half_bottom / self.legs.half_top);
        out.number("leg_splay", d.splay);
        out.length("leg_inset", self.legs.inset);
        out.length("back_height", self.back_height);
        out.angle("back_tilt", d.tilt);
        out.length("back_thickness", self.back_thickness);
        match d.back_style {
            BackStyle::Solid => out.variant("back_style", "solid"),
            BackStyle::VerticalSlats { .. } => out.variant("back_style", "vertical_slats"),
            BackStyle::HorizontalSlats { .. } => out.variant("back_style", "horizontal_slats"),
        }
        // Posts, top rail and slats.
        out.count("back_parts", self.back.parts.len());
        if let Some(arms) = &self.arms {
            out.variant("arms", "yes");
            out.length(
                "arm_height",
                arms.rest.centre.y + arms.rest.half.y - d.seat_height,
            );
            out.length("arm_width", 2.0 * arms.rest.half.x);
            out.length("arm_thickness", 2.0 * arms.rest.half.y);
            out.length("arm_support_depth", 2.0 * arms.post.half.z);
        } else {
            out.variant("arms", "no");
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let seat_top = self.seat_centre.y + self.seat_half.y;
        let seat_bottom = self.seat_centre.y - self.seat_half.y;
        let (leg_centre, _) = self.legs.section_at(0.5 * self.legs.top_y);
        let (foot, _) = self.legs.section_at(0.0);
        let first = self.back.parts[0];
        super::Probes {
            inside: vec![
                self.seat_centre,
                Vec3::new(leg_centre.x, 0.5 * self.legs.top_y, -leg_centre.y),
                Vec3::new(-foot.x, 0.005, foot.y),
                self.back_frame
                    .to_parent(first.centre + Vec3::Y * 0.25 * first.half.y),
            ],
            outside: vec![
                Vec3::new(0.0, seat_top + 0.08, -0.25 * self.seat_half.z * 2.0),
                Vec3::new(0.0, 0.5 * seat_bottom, 0.0),
                Vec3::new(0.0, -0.02, 0.0),
            ],
        }
    }
}
