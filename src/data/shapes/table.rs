//! Tables: a rectangular or round top on four (optionally tapered) legs, with an apron or
//! stretchers, or on a pedestal with a disc or cross foot.
//!
//! Raw frame: top 1 wide along X, floor at `y = 0`. Legs and columns are smooth-unioned with the
//! top (and the column with its foot) with blend radii kept below half the top's thickness and
//! the legs' inset, so the blends never reach an extreme of the box: the box is the plain union
//! of the parts' boxes.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf;
use super::{ParameterWriter, RawSolid, chance, uniform};
use crate::geometry::Aabb;

const WIDTH: f32 = 1.0;

/// Shape of the top.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Top {
    /// Rectangle `WIDTH` × `depth_ratio · WIDTH`.
    Rectangular { depth_ratio: f32 },
    /// Disc of diameter `WIDTH`.
    Round,
}

/// Leg cross-section.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LegSection {
    Square,
    Round,
}

/// What joins four legs below the top.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Frame {
    None,
    /// Boards (a band for round tops) under the top between the legs.
    Apron {
        height: f32,
        thickness_ratio: f32,
    },
    /// Bars between the legs near the floor (a box of four for rectangular tops, an X for round).
    Stretchers {
        height_ratio: f32,
        thickness_ratio: f32,
    },
}

/// Foot of a pedestal.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Foot {
    Disc {
        radius: f32,
        thickness_fraction: f32,
    },
    Cross {
        length: f32,
        width_fraction: f32,
        height_fraction: f32,
    },
}

/// What carries the top.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Support {
    Legs {
        section: LegSection,
        thickness_fraction: f32,
        taper: f32,
        inset: f32,
        frame: Frame,
    },
    Pedestal {
        column_radius: f32,
        column_taper: f32,
        foot: Foot,
    },
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct TableDesign {
    top: Top,
    height: f32,
    top_fraction: f32,
    top_rounding: f32,
    support: Support,
}

impl TableDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let top = if chance(rng, 0.5) {
            Top::Rectangular {
                depth_ratio: uniform(rng, 0.45, 1.0),
            }
        } else {
            Top::Round
        };
        let support = if chance(rng, 0.65) {
            let frame = match uniform(rng, 0.0, 3.0) as usize {
                0 => Frame::None,
                1 => Frame::Apron {
                    height: uniform(rng, 0.05, 0.12),
                    thickness_ratio: uniform(rng, 0.4, 0.8),
                },
                _ => Frame::Stretchers {
                    height_ratio: uniform(rng, 0.12, 0.35),
                    thickness_ratio: uniform(rng, 0.5, 0.8),
                },
            };
            Support::Legs {
                section: if chance(rng, 0.5) {
                    LegSection::Square
                } else {
                    LegSection::Round
                },
                thickness_fraction: uniform(rng, 0.03, 0.07),
                taper: uniform(rng, 0.55, 1.0),
                inset: uniform(rng, 0.02, 0.1),
                frame,
            }
        } else {
            let foot = if chance(rng, 0.5) {
                Foot::Disc {
                    radius: uniform(rng, 0.2, 0.42),
                    thickness_fraction: uniform(rng, 0.025, 0.05),
                }
            } else {
                Foot::Cross {
                    length: uniform(rng, 0.22, 0.42),
                    width_fraction: uniform(rng, 0.03, 0.06),
                    height_fraction: uniform(rng, 0.03, 0.06),
                }
            };
            Support::Pedestal {
                column_radius: uniform(rng, 0.035, 0.09),
                column_taper: uniform(rng, 0.6, 1.4),
                foot,
            }
        };
        Self {
            top,
            height: uniform(rng, 0.35, 1.0),
            top_fraction: uniform(rng, 0.025, 0.06),
            top_rounding: uniform(rng, 0.1, 0.9),
            support,
        }
    }

    pub(super) fn build(&self, unit: f32) -> Table {
        let thickness = self.top_fraction * unit;
        let half_depth = match self.top {
            Top::Rectangular { depth_ratio } => 0.5 * WIDTH * depth_ratio,
            Top::Round => 0.5 * WIDTH,
        };
        let height = self.height;
        let top_centre_y = height - 0.5 * thickness;
        let rounding = self.top_rounding * 0.5 * thickness;
        let under_top = height - thickness;
        // Parts reach into the top's middle; blends stay below half its thickness so they never
        // bulge above it.
        let joint_y = top_centre_y;
        let support = match self.support {
            Support::Legs {
                section,
                thickness_fraction,
                taper,
                inset,
                frame,
            } => {
                let half_top = 0.5 * thickness_fraction * unit;
                let blend = (0.35 * 2.0 * half_top).min(0.45 * thickness);
                let inset = inset.max(blend + 0.005);
                let centres = match self.top {
                    Top::Rectangular { .. } => {
                        let x = 0.5 * WIDTH - inset - half_top;
                        let z = half_depth - inset - half_top;
                        [
                            Vec2::new(x, z),
                            Vec2::new(-x, z),
                            Vec2::new(x, -z),
                            Vec2::new(-x, -z),
                        ]
                    }
                    Top::Round => {
                        // The leg's outer corner (or edge) stays `inset` inside the rim.
                        let reach = match section {
                            LegSection::Square => half_top * std::f32::consts::SQRT_2,
                            LegSection::Round => half_top,
                        };
                        let r = 0.5 * WIDTH - inset - reach;
                        let c = r * std::f32::consts::FRAC_1_SQRT_2;
                        [
                            Vec2::new(c, c),
                            Vec2::new(-c, c),
                            Vec2::new(c, -c),
                            Vec2::new(-c, -c),
                        ]
                    }
                };
                // Even a tapered foot stays resolvable.
                let half_bottom = (half_top * taper).max(0.012 * unit).min(half_top);
                let slope = (half_top - half_bottom) / joint_y;
                let growth = match section {
                    LegSection::Square => std::f32::consts::SQRT_2 * slope,
                    LegSection::Round => slope,
                };
                let frame = self.build_frame(
                    frame,
                    &centres,
                    half_top,
                    half_bottom,
                    joint_y,
                    under_top,
                    thickness,
                    unit,
                );
                SupportGeometry::Legs(Legs {
                    section,
                    centres,
                    half_top,
                    half_bottom,
                    top_y: joint_y,
                    inverse_lipschitz: 1.0 / (1.0 + growth * growth).sqrt(),
                    blend,
                    inset,
                    frame,
                })
            }
            Support::Pedestal {
                column_radius,
                column_taper,
                foot,
            } => {
                let radius_top = column_radius;
                let radius_bottom = column_radius * column_taper;
                let foot = match foot {
                    Foot::Disc {
                        radius,
                        thickness_fraction,
                    } => FootGeometry::Disc {
                        radius: radius.min(0.95 * half_depth).max(radius_bottom + 0.03),
                        thickness: thickness_fraction * unit,
                    },
                    Foot::Cross {
                        length,
                        width_fraction,
                        height_fraction,
                    } => FootGeometry::Cross {
                        length: length.min(0.95 * half_depth).max(radius_bottom + 0.05),
                        half_width: 0.5 * width_fraction * unit,
                        thickness: height_fraction * unit,
                    },
                };
                let foot_thickness = foot.thickness();
                let foot_blend = (0.5 * radius_bottom).min(0.8 * foot_thickness);
                let top_blend = (0.5 * radius_top).min(0.45 * thickness);
                // The column starts inside the foot but at least one blend radius above the floor,
                // so its blend cannot reach below y = 0.
                let bottom_y = foot_blend.max(0.5 * foot_thickness);
                SupportGeometry::Pedestal(Pedestal {
                    radius_top,
                    radius_bottom,
                    bottom_y,
                    top_y: joint_y,
                    foot,
                    foot_blend,
                    top_blend,
                })
            }
        };
        Table {
            design: self.clone(),
            thickness,
            half_depth,
            rounding,
            support,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn build_frame(
        &self,
        frame: Frame,
        centres: &[Vec2; 4],
        half_top: f32,
        half_bottom: f32,
        joint_y: f32,
        under_top: f32,
        thickness: f32,
        unit: f32,
    ) -> FrameGeometry {
        // Boards and bars are never thinner than 0.022 (model units), nor wider than the leg.
        let thick = |ratio: f32, leg_half: f32| (ratio * leg_half).max(0.011 * unit).min(leg_half);
        let half_at =
            |y: f32| half_bottom + (half_top - half_bottom) * (y / joint_y).clamp(0.0, 1.0);
        match frame {
            Frame::None => FrameGeometry::None,
            Frame::Apron {
                height,
                thickness_ratio,
            } => {
                let bottom = (under_top - height).max(0.5 * under_top);
                let half_height = 0.5 * (under_top + 0.5 * thickness - bottom);
                let centre_y = bottom + half_height;
                let half_thickness = thick(thickness_ratio, half_at(bottom));
                match self.top {
                    Top::Rectangular { .. } => FrameGeometry::Boards {
                        centre_y,
                        half_height,
                        half_thickness,
                        corner: centres[0].abs(),
                    },
                    Top::Round => FrameGeometry::Band {
                        radius: centres[0].length(),
                        centre_y,
                        half_height,
                        half_thickness,
                    },
                }
            }
            Frame::Stretchers {
                height_ratio,
                thickness_ratio,
            } => {
                let y = height_ratio * under_top;
                let half = thick(thickness_ratio, half_at(y));
                match self.top {
                    Top::Rectangular { .. } => FrameGeometry::Boards {
                        centre_y: y,
                        half_height: half,
                        half_thickness: half,
                        corner: centres[0].abs(),
                    },
                    Top::Round => FrameGeometry::Cross {
                        centre_y: y,
                        half_length: centres[0].length(),
                        half,
                    },
                }
            }
        }
    }
}

/// Parts joining the legs.
#[derive(Debug, Clone)]
enum FrameGeometry {
    None,
    /// Four axis-aligned bars along the sides of the rectangle with corner `corner` (the legs'
    /// centres): an apron when high, a box stretcher when low.
    Boards {
        centre_y: f32,
        half_height: f32,
        half_thickness: f32,
        corner: Vec2,
    },
    /// A band of `radius` through the legs (apron of a round table).
    Band {
        radius: f32,
        centre_y: f32,
        half_height: f32,
        half_thickness: f32,
    },
    /// Two diagonal bars from leg to leg crossing at the centre.
    Cross {
        centre_y: f32,
        half_length: f32,
        half: f32,
    },
}

impl FrameGeometry {
    fn signed_distance(&self, p: Vec3) -> f32 {
        match *self {
            Self::None => f32::INFINITY,
            Self::Boards {
                centre_y,
                half_height,
                half_thickness,
                corner,
            } => {
                // Fold into the +X +Z quadrant: one board along X, one along Z.
                let q = Vec3::new(p.x.abs(), p.y - centre_y, p.z.abs());
                let rounding = 0.3 * half_thickness.min(half_height);
                let along_x = sdf::rounded_cuboid(
                    q - Vec3::new(0.0, 0.0, corner.y),
                    Vec3::new(corner.x, half_height, half_thickness),
                    rounding,
                );
                let along_z = sdf::rounded_cuboid(
                    q - Vec3::new(corner.x, 0.0, 0.0),
                    Vec3::new(half_thickness, half_height, corner.y),
                    rounding,
                );
                along_x.min(along_z)
            }
            Self::Band {
                radius,
                centre_y,
                half_height,
                half_thickness,
            } => {
                let r = Vec2::new(p.x, p.z).length();
                sdf::rounded_rectangle(
                    Vec2::new(r - radius, p.y - centre_y),
                    Vec2::new(half_thickness, half_height),
                    0.3 * half_thickness.min(half_height),
                )
            }
            Self::Cross {
                centre_y,
                half_length,
                half,
            } => {
                let s = std::f32::consts::FRAC_1_SQRT_2;
                let u = (p.x + p.z) * s;
                let v = (p.z - p.x) * s;
                let size = Vec3::new(half_length, half, half);
                let a = sdf::rounded_cuboid(Vec3::new(u, p.y - centre_y, v), size, 0.3 * half);
                let b = sdf::rounded_cuboid(Vec3::new(v, p.y - centre_y, u), size, 0.3 * half);
                a.min(b)
            }
        }
    }
}

/// Four vertical legs.
#[derive(Debug, Clone)]
struct Legs {
    section: LegSection,
    centres: [Vec2; 4],
    half_top: f32,
    half_bottom: f32,
    top_y: f32,
    inverse_lipschitz: f32,
    blend: f32,
    inset: f32,
    frame: FrameGeometry,
}

impl Legs {
    /// One tapered leg centred at `centre`, from the floor to `top_y`. Its half width changes
    /// with height, so its section distance is divided by the Lipschitz constant that brings.
    fn leg(&self, p: Vec3, centre: Vec2) -> f32 {
        let t = (p.y / self.top_y).clamp(0.0, 1.0);
        let half = self.half_bottom + (self.half_top - self.half_bottom) * t;
        let q = Vec2::new(p.x, p.z) - centre;
        let section = match self.section {
            LegSection::Square => sdf::rounded_rectangle(q, Vec2::splat(half), 0.2 * half),
            LegSection::Round => sdf::circle(q, half),
        };
        let half_height = 0.5 * self.top_y;
        (section * self.inverse_lipschitz).max((p.y - half_height).abs() - half_height)
    }

    fn signed_distance(&self, p: Vec3) -> f32 {
        // The legs sit symmetrically: fold into the quadrant of the first one.
        let folded = Vec3::new(p.x.abs(), p.y, p.z.abs());
        let centre = self.centres[0].abs();
        self.leg(folded, centre).min(self.frame.signed_distance(p))
    }
}

/// Foot of a pedestal.
#[derive(Debug, Clone)]
enum FootGeometry {
    Disc {
        radius: f32,
        thickness: f32,
    },
    Cross {
        length: f32,
        half_width: f32,
        thickness: f32,
    },
}

impl FootGeometry {
    fn thickness(&self) -> f32 {
        match *self {
            Self::Disc { thickness, .. } | Self::Cross { thickness, .. } => thickness,
        }
    }

    fn signed_distance(&self, p: Vec3) -> f32 {
        match *self {
            Self::Disc { radius, thickness } => {
                let half = 0.5 * thickness;
                sdf::rounded_cylinder_y(p - Vec3::Y * half, radius, half, 0.4 * half)
            }
            Self::Cross {
                length,
                half_width,
                thickness,
            } => {
                let half = 0.5 * thickness;
                let q = Vec3::new(p.x.abs(), p.y - half, p.z.abs());
                let size = Vec3::new(0.5 * length, half, half_width);
                let rounding = 0.4 * half.min(half_width);
                let a = sdf::rounded_cuboid(q - Vec3::X * size.x, size, rounding);
                let b = sdf::rounded_cuboid(
                    Vec3::new(q.z, q.y, q.x) - Vec3::X * size.x,
                    size,
                    rounding,
                );
                a.min(b)
            }
        }
    }

    fn bounds(&self) -> Aabb {
        let (reach, thickness) = match *self {
            Self::Disc { radius, thickness } => (Vec2::splat(radius), thickness),
            Self::Cross {
                length, thickness, ..
            } => (Vec2::splat(length), thickness),
        };
        Aabb::new(
            Vec3::new(-reach.x, 0.0, -reach.y),
            Vec3::new(reach.x, thickness, reach.y),
        )
    }
}

/// A central column on a foot.
#[derive(Debug, Clone)]
struct Pedestal {
    radius_top: f32,
    radius_bottom: f32,
    bottom_y: f32,
    top_y: f32,
    foot: FootGeometry,
    foot_blend: f32,
    top_blend: f32,
}

impl Pedestal {
    fn column(&self, p: Vec3) -> f32 {
        let half = 0.5 * (self.top_y - self.bottom_y);
        let centre = Vec3::Y * (self.bottom_y + half);
        sdf::tapered_cylinder_y(p - centre, half, self.radius_bottom, self.radius_top)
    }
}

/// How the top is carried.
#[derive(Debug, Clone)]
enum SupportGeometry {
    Legs(Legs),
    Pedestal(Pedestal),
}

/// A built table in its raw frame.
#[derive(Debug, Clone)]
pub(super) struct Table {
    design: TableDesign,
    thickness: f32,
    half_depth: f32,
    rounding: f32,
    support: SupportGeometry,
}

impl Table {
    fn top(&self, p: Vec3) -> f32 {
        let q = p - Vec3::Y * (self.design.height - 0.5 * self.thickness);
        let half = 0.5 * self.thickness;
        match self.design.top {
            Top::Rectangular { .. } => sdf::rounded_cuboid(
                q,
                Vec3::new(0.5 * WIDTH, half, self.half_depth),
                self.rounding,
            ),
            Top::Round => sdf::rounded_cylinder_y(q, 0.5 * WIDTH, half, self.rounding),
        }
    }
}

impl RawSolid for Table {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let top = self.top(p);
        match &self.support {
            SupportGeometry::Legs(legs) => {
                sdf::smooth_union(top, legs.signed_distance(p), legs.blend)
            }
            SupportGeometry::Pedestal(ped) => {
                let column = ped.column(p);
                let lower = sdf::smooth_union(column, ped.foot.signed_distance(p), ped.foot_blend);
                sdf::smooth_union(top, lower, ped.top_blend)
            }
        }
    }

    fn raw_bounds(&self) -> Aabb {
        let top = Aabb::new(
            Vec3::new(
                -0.5 * WIDTH,
                self.design.height - self.thickness,
                -self.half_depth,
            ),
            Vec3::new(0.5 * WIDTH, self.design.height, self.half_depth),
        );
        let floor = match &self.support {
            // Legs and their frame stand inside the top's outline.
            SupportGeometry::Legs(_) => Aabb::new(Vec3::ZERO, Vec3::ZERO),
            SupportGeometry::Pedestal(ped) => ped.foot.bounds(),
        };
        top.union(floor)
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.length("width", WIDTH);
        out.length("depth", 2.0 * self.half_depth);
        out.length("height", d.height);
        out.variant(
            "top",
            if d.top == Top::Round {
                "round"
            } else {
                "rectangular"
            },
        );
        out.length("top_thickness", self.thickness);
        out.length("top_edge_rounding", self.rounding);
        match &self.support {
            SupportGeometry::Legs(legs) => {
                out.variant("support", "four_legs");
                out.variant(
                    "leg_section",
                    if legs.section == LegSection::Square {
                        "square"
                    } else {
                        "round"
                    },
                );
                out.length("leg_thickness_top", 2.0 * legs.half_top);
                out.length("leg_thickness_bottom", 2.0 * legs.half_bottom);
                out.number("leg_taper", legs.half_bottom / legs.half_top);
                out.length("leg_inset", legs.inset);
                out.length("leg_blend", legs.blend);
                match &legs.frame {
                    FrameGeometry::None => out.variant("frame", "none"),
                    FrameGeometry::Boards {
                        centre_y,
                        half_height,
                        half_thickness,
                        ..
                    } => {
                        let apron = matches!(
                            d.support,
                            Support::Legs {
                                frame: Frame::Apron { .. },
                                ..
                            }
                        );
                        out.variant("frame", if apron { "apron" } else { "box_stretcher" });
                        out.length("frame_height", *centre_y);
                        out.length("frame_board_height", 2.0 * half_height);
                        out.length("frame_board_thickness", 2.0 * half_thickness);
                    }
                    FrameGeometry::Band {
                        centre_y,
                        half_height,
                        half_thickness,
                        ..
                    } => {
                        out.variant("frame", "apron");
                        out.length("frame_height", *centre_y);
                        out.length("frame_board_height", 2.0 * half_height);
                        out.length("frame_board_thickness", 2.0 * half_thickness);
                    }
                    FrameGeometry::Cross { centre_y, half, .. } => {
                        out.variant("frame", "cross_stretcher");
                        out.length("frame_height", *centre_y);
                        out.length("frame_board_height", 2.0 * half);
                        out.length("frame_board_thickness", 2.0 * half);
                    }
                }
            }
            SupportGeometry::Pedestal(ped) => {
                out.variant("support", "pedestal");
                out.length("column_radius_top", ped.radius_top);
                out.length("column_radius_bottom", ped.radius_bottom);
                match ped.foot {
                    FootGeometry::Disc { radius, thickness } => {
                        out.variant("foot", "disc");
                        out.length("foot_radius", radius);
                        out.length("foot_thickness", thickness);
                    }
                    FootGeometry::Cross {
                        length,
                        half_width,
                        thickness,
                    } => {
                        out.variant("foot", "cross");
                        out.length("foot_radius", length);
                        out.length("foot_arm_width", 2.0 * half_width);
                        out.length("foot_thickness", thickness);
                    }
                }
            }
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let h = self.design.height;
        let under = h - self.thickness;
        let mut probes = super::Probes {
            inside: vec![Vec3::new(0.0, h - 0.5 * self.thickness, 0.0)],
            outside: vec![Vec3::new(0.0, h + 0.05, 0.0), Vec3::new(0.0, -0.02, 0.0)],
        };
        match &self.support {
            SupportGeometry::Legs(legs) => {
                let c = legs.centres[0];
                probes.inside.push(Vec3::new(c.x, 0.5 * under, c.y));
                probes.inside.push(Vec3::new(-c.x, 0.01, -c.y));
                // Between the legs: above any stretcher, below any apron.
                let (low, high) = match legs.frame {
                    FrameGeometry::None => (0.0, under),
                    FrameGeometry::Boards {
                        centre_y,
                        half_height,
                        ..
                    }
                    | FrameGeometry::Band {
                        centre_y,
                        half_height,
                        ..
                    } => {
                        if centre_y > 0.5 * under {
                            (0.0, centre_y - half_height)
                        } else {
                            (centre_y + half_height, under)
                        }
                    }
                    FrameGeometry::Cross { centre_y, half, .. } => (centre_y + half, under),
                };
                probes.outside.push(Vec3::new(0.0, 0.5 * (low + high), 0.0));
            }
            SupportGeometry::Pedestal(ped) => {
                probes.inside.push(Vec3::new(0.0, 0.5 * h, 0.0));
                probes
                    .inside
                    .push(Vec3::new(0.0, 0.5 * ped.foot.thickness(), 0.0));
                let r = ped.radius_top.max(ped.radius_bottom);
                probes
                    .outside
                    .push(Vec3::new(0.5 * (r + self.half_depth), 0.5 * under, 0.0));
            }
        }
        probes
    }
}
