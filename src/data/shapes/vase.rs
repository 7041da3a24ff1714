//! Vases and jars: a radius profile of revolution with a foot, a belly and a neck.
//!
//! Raw frame: height about 1, base on `y = 0`, axis along Y. An open vase is a hollow wall of
//! constant thickness around a revolved centre curve (smooth monotone interpolation of the
//! control radii), with a flared or a rolled (beaded) rim. A jar is a solid of revolution with a
//! lid that overhangs the neck and a knob; like the reference's TSDF-fused meshes it has no
//! inner void. Either may be fluted: the radius is modulated as `r · (1 − a·cos nθ)`, which keeps
//! the field Lipschitz with a constant we divide by.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf::{self, Polyline2, RevolvedRegion};
use super::{ParameterWriter, RawSolid, chance, uniform};
use crate::geometry::Aabb;

/// Samples of the side curve between the foot and the rim.
const SIDE_SEGMENTS: usize = 40;

/// How the vase ends at the top.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// Hollow, open at the top.
    Open { rim: Rim },
    /// Solid, with a lid over the neck and a knob on the lid.
    Jar(JarDesign),
}

/// Lid and knob of a jar.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JarDesign {
    neck_length: f32,
    lid_overhang: f32,
    lid_height: f32,
    lid_rounding: f32,
    knob_radius: f32,
    stem_height: f32,
    stem_ratio: f32,
}

/// Rim of an open vase.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Rim {
    /// The radius grows from the neck to the rim by `ratio`.
    Flared { ratio: f32 },
    /// A bead rolled over the outside of the lip; `ratio` is the rim over the neck radius.
    Rolled { ratio: f32, bead: f32 },
}

/// Vertical flutes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Flutes {
    /// A multiple of 4, so the outermost ridges lie on the X and Z axes (the box stays exact).
    count: u32,
    /// Relative depth `a` of the modulation `r · (1 − a·cos nθ)`.
    depth: f32,
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct VaseDesign {
    kind: Kind,
    base_radius: f32,
    belly_radius: f32,
    belly_height: f32,
    neck_ratio: f32,
    neck_height: f32,
    wall_fraction: f32,
    base_corner: f32,
    flutes: Option<Flutes>,
}

impl VaseDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let kind = if chance(rng, 0.6) {
            let rim = if chance(rng, 0.5) {
                Rim::Flared {
                    ratio: uniform(rng, 1.1, 1.9),
                }
            } else {
                Rim::Rolled {
                    ratio: uniform(rng, 0.95, 1.15),
                    bead: uniform(rng, 0.9, 1.7),
                }
            };
            Kind::Open { rim }
        } else {
            Kind::Jar(JarDesign {
                neck_length: uniform(rng, 0.03, 0.12),
                lid_overhang: uniform(rng, 0.06, 0.3),
                lid_height: uniform(rng, 0.04, 0.09),
                lid_rounding: uniform(rng, 0.2, 0.8),
                knob_radius: uniform(rng, 0.03, 0.06),
                stem_height: uniform(rng, 0.0, 0.05),
                stem_ratio: uniform(rng, 0.4, 0.8),
            })
        };
        let belly_radius = uniform(rng, 0.16, 0.4);
        let belly_height = uniform(rng, 0.2, 0.55);
        let flutes = chance(rng, 0.4).then(|| {
            let count = [8, 12, 16][(uniform(rng, 0.0, 3.0) as usize).min(2)];
            // Steeper flutes would thin the wall where it turns: keep a·n ≤ 0.6.
            let depth = uniform(rng, 0.015, (0.6 / count as f32).min(0.05));
            Flutes { count, depth }
        });
        Self {
            kind,
            base_radius: belly_radius * uniform(rng, 0.4, 0.95),
            belly_radius,
            belly_height,
            neck_ratio: uniform(rng, 0.3, 0.85),
            neck_height: belly_height + uniform(rng, 0.15, (0.86 - belly_height).max(0.16)),
            wall_fraction: uniform(rng, 0.028, 0.045),
            base_corner: uniform(rng, 0.5, 2.0),
            flutes,
        }
    }

    pub(super) fn build(&self, unit: f32) -> Vase {
        let wall = self.wall_fraction * unit;
        let neck = (self.belly_radius * self.neck_ratio).max(0.04 * unit + wall);
        let corner = (self.base_corner * wall)
            .min(0.4 * self.base_radius)
            .min(0.3 * self.belly_height);
        let (profile, radius_max, top) = match self.kind {
            Kind::Open { rim } => self.open_profile(unit, wall, neck, corner, rim),
            Kind::Jar(jar) => self.jar_profile(&jar, unit, neck, corner),
        };
        let flute = self.flutes.map(|f| {
            let a = f.depth;
            let lipschitz = ((1.0 + a) * (1.0 + a) + (a * f.count as f32).powi(2)).sqrt();
            (f, 1.0 / lipschitz)
        });
        // Flutes push the surface out by 1/(1 − a) on their ridges.
        let grow = flute.map_or(1.0, |(f, _)| 1.0 / (1.0 - f.depth));
        let mut radius_max = radius_max * grow;
        let mut top = top;
        if let Profile::Jar { lid, knob, .. } = &profile {
            radius_max = radius_max.max(lid.half.x).max(knob.ball_radius);
            top = top
                .max(lid.centre.y + lid.half.y)
                .max(knob.ball.y + knob.ball_radius);
        }
        Vase {
            design: self.clone(),
            wall,
            neck,
            corner,
            profile,
            flute,
            radius_max,
            top,
        }
    }

    /// Control knots `(y, radius)` of the side, from the foot to `y_end`.
    fn side_knots(&self, y_start: f32, base: f32, belly: f32, neck: f32) -> ([f32; 3], [f32; 3]) {
        let y_b = self.belly_height.max(y_start + 0.05);
        let y_n = self.neck_height.max(y_b + 0.1);
        ([y_start, y_b, y_n], [base, belly, neck])
    }

    fn open_profile(
        &self,
        unit: f32,
        wall: f32,
        neck: f32,
        corner: f32,
        rim: Rim,
    ) -> (Profile, f32, f32) {
        let half = 0.5 * wall;
        let y_top = 1.0 - half;
        let base_c = self.base_radius - half;
        let belly_c = self.belly_radius - half;
        let neck_c = neck - half;
        let (rim_c, bead) = match rim {
            Rim::Flared { ratio } => ((neck_c * ratio).min(belly_c * 1.15).max(neck_c), None),
            Rim::Rolled { ratio, bead } => {
                let rim_c = (neck_c * ratio).max(0.04 * unit + half);
                let radius = bead * wall;
                (
                    rim_c,
                    Some((
                        Vec2::new(rim_c - 0.3 * wall + radius, y_top - 0.5 * radius),
                        radius,
                    )),
                )
            }
        };
        let y_side = half + corner;
        let (y, r) = self.side_knots(y_side, base_c, belly_c, neck_c);
        let y_n = y[2].min(y_top - 0.05);
        let knots = [y[0], y[1].min(y_n - 0.05), y_n, y_top];
        let radii = [r[0], r[1], r[2], rim_c];

        let mut centre = vec![Vec2::new(0.0, half)];
        let corner_centre = Vec2::new(base_c - corner, half + corner);
        centre.extend(sdf::arc(
            corner_centre,
            corner,
            -std::f32::consts::FRAC_PI_2,
            0.0,
            8,
        ));
        centre.extend((1..=SIDE_SEGMENTS).map(|i| {
            let yy = y_side + (y_top - y_side) * i as f32 / SIDE_SEGMENTS as f32;
            Vec2::new(sdf::monotone_cubic(&knots, &radii, yy), yy)
        }));
        let centre = Polyline2::new(centre);
        let (_, hi) = centre.bounds();
        let mut radius_max = hi.x + half;
        let mut top = hi.y + half;
        if let Some((c, radius)) = bead {
            radius_max = radius_max.max(c.x + radius);
            top = top.max(c.y + radius);
        }
        (
            Profile::Open {
                centre,
                half_wall: half,
                bead,
                rim,
                knots,
                radii,
            },
            radius_max,
            top,
        )
    }

    fn jar_profile(
        &self,
        jar: &JarDesign,
        unit: f32,
        neck: f32,
        corner: f32,
    ) -> (Profile, f32, f32) {
        let JarDesign {
            neck_length,
            lid_overhang,
            lid_height,
            lid_rounding,
            knob_radius,
            stem_height,
            stem_ratio,
        } = *jar;
        let (y, r) = self.side_knots(corner, self.base_radius, self.belly_radius, neck);
        let y_seat = y[2] + neck_length;
        let mut boundary = vec![Vec2::ZERO];
        let corner_centre = Vec2::new(self.base_radius - corner, corner);
        boundary.extend(sdf::arc(
            corner_centre,
            corner,
            -std::f32::consts::FRAC_PI_2,
            0.0,
            8,
        ));
        boundary.extend((1..=SIDE_SEGMENTS).map(|i| {
            let yy = y[0] + (y[2] - y[0]) * i as f32 / SIDE_SEGMENTS as f32;
            Vec2::new(sdf::monotone_cubic(&y, &r, yy), yy)
        }));
        boundary.push(Vec2::new(neck, y_seat));
        boundary.push(Vec2::new(0.0, y_seat));
        let body = RevolvedRegion::new(Polyline2::new(boundary));
        let (_, hi) = body.boundary().bounds();

        let lid_height = lid_height.max(0.04 * unit);
        let lid_half = Vec2::new(neck * (1.0 + lid_overhang), 0.5 * lid_height);
        // The lid's skirt comes down over the neck by a third of its height.
        let lid_centre = Vec2::new(0.0, y_seat - lid_height / 3.0 + lid_half.y);
        let lid = Lid {
            centre: lid_centre,
            half: lid_half,
            rounding: lid_rounding * lid_half.min_element(),
        };
        let lid_top = lid_centre.y + lid_half.y;
        let ball_radius = knob_radius.max(0.025 * unit);
        let stem_radius = (stem_ratio * ball_radius).max(0.015 * unit);
        let ball = Vec2::new(0.0, lid_top + stem_height + 0.7 * ball_radius);
        let knob = Knob {
            ball,
            ball_radius,
            stem_centre: Vec2::new(0.0, 0.5 * (lid_top - 0.5 * lid_height + ball.y)),
            stem_half: Vec2::new(stem_radius, 0.5 * (ball.y - lid_top + 0.5 * lid_height)),
            blend: 0.5 * stem_radius,
        };
        (
            Profile::Jar {
                body,
                lid,
                knob,
                neck_length,
                knots: y,
            },
            hi.x,
            hi.y,
        )
    }
}

/// The lid: a rounded rectangle in the `(r, y)` plane, symmetric about the axis.
#[derive(Debug, Clone)]
struct Lid {
    centre: Vec2,
    half: Vec2,
    rounding: f32,
}

/// The knob: a ball on a stem, blended into the lid.
#[derive(Debug, Clone)]
struct Knob {
    ball: Vec2,
    ball_radius: f32,
    stem_centre: Vec2,
    stem_half: Vec2,
    blend: f32,
}

/// The 2-D profile in the `(r, y)` half-plane.
#[derive(Debug, Clone)]
enum Profile {
    Open {
        centre: Polyline2,
        half_wall: f32,
        bead: Option<(Vec2, f32)>,
        rim: Rim,
        knots: [f32; 4],
        radii: [f32; 4],
    },
    Jar {
        body: RevolvedRegion,
        lid: Lid,
        knob: Knob,
        neck_length: f32,
        knots: [f32; 3],
    },
}

/// A built vase or jar in its raw frame.
#[derive(Debug, Clone)]
pub(super) struct Vase {
    design: VaseDesign,
    wall: f32,
    neck: f32,
    corner: f32,
    profile: Profile,
    /// Flutes and the inverse of the Lipschitz constant they bring.
    flute: Option<(Flutes, f32)>,
    radius_max: f32,
    top: f32,
}

impl Vase {
    /// The fluted radius `r · (1 − a·cos nθ)` and the factor that keeps the field 1-Lipschitz,
    /// or the plain radius and 1.
    #[inline]
    fn fluted_radius(&self, p: Vec3, r: f32) -> (f32, f32) {
        let Some((f, inverse_lipschitz)) = self.flute else {
            return (r, 1.0);
        };
        if r <= 0.0 {
            return (0.0, inverse_lipschitz);
        }
        // cos(nθ) by the Chebyshev recurrence from cos θ = x / r: no trigonometry per query.
        let c = (p.x / r).clamp(-1.0, 1.0);
        let (mut previous, mut current) = (1.0f32, c);
        for _ in 1..f.count {
            let next = 2.0 * c * current - previous;
            previous = current;
            current = next;
        }
        (r * (1.0 - f.depth * current), inverse_lipschitz)
    }
}

impl RawSolid for Vase {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let r = Vec2::new(p.x, p.z).length();
        let (fluted, scale) = self.fluted_radius(p, r);
        let q = Vec2::new(fluted, p.y);
        match &self.profile {
            Profile::Open {
                centre,
                half_wall,
                bead,
                ..
            } => {
                let mut d = centre.distance(q) - half_wall;
                if let Some((c, radius)) = bead {
                    d = d.min(sdf::circle(q - *c, *radius));
                }
                d * scale
            }
            Profile::Jar {
                body, lid, knob, ..
            } => {
                let body = body.signed_distance(q) * scale;
                let plain = Vec2::new(r, p.y);
                let lid = sdf::rounded_rectangle(plain - lid.centre, lid.half, lid.rounding);
                let stem = sdf::rectangle(plain - knob.stem_centre, knob.stem_half);
                let knob_d = stem.min(sdf::circle(plain - knob.ball, knob.ball_radius));
                body.min(sdf::smooth_union(lid, knob_d, knob.blend))
            }
        }
    }

    fn raw_bounds(&self) -> Aabb {
        let r = self.radius_max;
        Aabb::new(Vec3::new(-r, 0.0, -r), Vec3::new(r, self.top, r))
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.length("height", self.top);
        out.length("base_radius", d.base_radius);
        out.length("belly_radius", d.belly_radius);
        out.length("neck_radius", self.neck);
        out.length("base_corner_radius", self.corner);
        match d.flutes {
            None => out.variant("surface", "smooth"),
            Some(f) => {
                out.variant("surface", "fluted");
                out.count("flute_count", f.count as usize);
                out.number("flute_depth", f.depth);
            }
        }
        match &self.profile {
            Profile::Open {
                bead,
                rim,
                knots,
                radii,
                ..
            } => {
                out.variant("kind", "open_vase");
                out.length("belly_height", knots[1]);
                out.length("neck_height", knots[2]);
                out.length("wall_thickness", self.wall);
                out.length("rim_radius", radii[3] + 0.5 * self.wall);
                match rim {
                    Rim::Flared { ratio } => {
                        out.variant("rim", "flared");
                        out.number("rim_flare", *ratio);
                    }
                    Rim::Rolled { .. } => {
                        out.variant("rim", "rolled");
                        out.length("rim_bead_radius", bead.map_or(0.0, |b| b.1));
                    }
                }
            }
            Profile::Jar {
                lid,
                knob,
                neck_length,
                knots,
                ..
            } => {
                out.variant("kind", "jar_with_lid");
                out.length("belly_height", knots[1]);
                out.length("neck_height", knots[2]);
                out.length("neck_length", *neck_length);
                out.length("lid_radius", lid.half.x);
                out.length("lid_height", 2.0 * lid.half.y);
                out.length("lid_rounding", lid.rounding);
                out.length("knob_radius", knob.ball_radius);
                out.length("knob_stem_radius", knob.stem_half.x);
                out.length("knob_stem_height", knob.ball.y - lid.centre.y - lid.half.y);
            }
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let grow = self.flute.map_or(1.0, |(f, _)| 1.0 / (1.0 - f.depth));
        let outside_side = Vec3::new(self.radius_max + 0.05, 0.5 * self.top, 0.0);
        let above = Vec3::new(0.0, self.top + 0.05, 0.0);
        match &self.profile {
            Profile::Open { knots, radii, .. } => super::Probes {
                // On the X axis a flute ridge sits at r / (1 − a).
                inside: vec![
                    Vec3::new(radii[1] * grow, knots[1], 0.0),
                    Vec3::new(0.0, knots[1], -radii[1] * grow),
                    Vec3::new(0.0, 0.5 * self.wall, 0.0),
                ],
                outside: vec![Vec3::new(0.0, knots[1], 0.0), above, outside_side],
            },
            Profile::Jar { lid, knob, .. } => super::Probes {
                inside: vec![
                    Vec3::new(0.0, self.design.belly_height, 0.0),
                    Vec3::new(0.0, lid.centre.y, 0.0),
                    Vec3::new(0.0, knob.ball.y, 0.0),
                ],
                outside: vec![above, outside_side],
            },
        }
    }
}
