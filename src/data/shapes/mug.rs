//! Mugs: a revolved wall with a bottom and a rounded rim, and zero, one or two handles.
//!
//! Raw frame: height 1, base on `y = 0`, axis along Y, the (first) handle towards +X in the XY
//! plane. The wall is a U-shaped polygon in the `(r, y)` half-plane whose convex corners are
//! rounded by insetting it and growing it back; a handle is a tube along a rounded-rectangle path
//! (a ring when the rectangle is a circle), smooth-unioned with the wall, and the cavity is then
//! subtracted again so the handle never shows inside.

use glam::{Vec2, Vec3};
use rand_chacha::ChaCha8Rng;

use super::sdf::{self, Polyline2, RevolvedRegion};
use super::{ParameterWriter, RawSolid, chance, clamp_low, uniform};
use crate::geometry::Aabb;

const HEIGHT: f32 = 1.0;

/// How many handles, and of what kind.
#[derive(Debug, Clone, Copy, PartialEq)]
enum HandlePath {
    /// A circular ring (torus segment once the wall is cut away).
    Ring,
    /// A rounded rectangle ("D" handle); `corner` is the corner radius over the smaller half side.
    RoundedRectangle { width_ratio: f32, corner: f32 },
}

/// Cross-section of the handle tube.
#[derive(Debug, Clone, Copy, PartialEq)]
enum HandleSection {
    Round,
    /// Rounded rectangle: `depth_ratio` is the out-of-plane over in-plane half size.
    Squarish {
        depth_ratio: f32,
        corner: f32,
    },
}

/// The sampled design.
#[derive(Debug, Clone)]
pub(super) struct MugDesign {
    radius: f32,
    taper: Option<f32>,
    wall_fraction: f32,
    bottom_ratio: f32,
    rim_rounding: f32,
    handles: usize,
    path: HandlePath,
    section: HandleSection,
    handle_height: f32,
    handle_size: f32,
    handle_gap: f32,
    tube_fraction: f32,
    blend_ratio: f32,
}

impl MugDesign {
    pub(super) fn sample(rng: &mut ChaCha8Rng) -> Self {
        let taper = if chance(rng, 0.5) {
            None
        } else if chance(rng, 0.5) {
            Some(uniform(rng, 0.76, 0.92))
        } else {
            Some(uniform(rng, 1.08, 1.28))
        };
        let handles = match uniform(rng, 0.0, 1.0) {
            x if x < 0.2 => 0,
            x if x < 0.85 => 1,
            _ => 2,
        };
        let path = if chance(rng, 0.5) {
            HandlePath::Ring
        } else {
            HandlePath::RoundedRectangle {
                width_ratio: uniform(rng, 0.55, 0.95),
                corner: uniform(rng, 0.35, 0.85),
            }
        };
        let section = if chance(rng, 0.5) {
            HandleSection::Round
        } else {
            HandleSection::Squarish {
                depth_ratio: uniform(rng, 0.9, 1.8),
                corner: uniform(rng, 0.3, 0.7),
            }
        };
        Self {
            radius: uniform(rng, 0.28, 0.52),
            taper,
            wall_fraction: uniform(rng, 0.026, 0.05),
            bottom_ratio: uniform(rng, 1.0, 2.2),
            rim_rounding: uniform(rng, 0.2, 0.9),
            handles,
            path,
            section,
            handle_height: uniform(rng, 0.42, 0.6),
            handle_size: uniform(rng, 0.6, 1.0),
            handle_gap: uniform(rng, 0.0, 1.0),
            tube_fraction: uniform(rng, 0.022, 0.038),
            blend_ratio: uniform(rng, 0.3, 0.8),
        }
    }

    pub(super) fn build(&self, unit: f32) -> Mug {
        let wall = self.wall_fraction * unit;
        let bottom = wall * self.bottom_ratio;
        let r0 = self.radius;
        let r1 = r0 * self.taper.unwrap_or(1.0);
        // Horizontal wall thickness: the wall is `wall` thick perpendicular to its slope.
        let slope = (r1 - r0) / HEIGHT;
        let wall_h = wall * (1.0 + slope * slope).sqrt();
        let outer = |y: f32| r0 + slope * y;
        let inner = |y: f32| outer(y) - wall_h;
        let rounding = self.rim_rounding * 0.5 * wall * 0.95;

        // Counter-clockwise U outline in (r, y); the last edge runs down the axis.
        let outline = [
            Vec2::new(0.0, 0.0),
            Vec2::new(r0, 0.0),
            Vec2::new(r1, HEIGHT),
            Vec2::new(inner(HEIGHT), HEIGHT),
            Vec2::new(inner(bottom), bottom),
            Vec2::new(0.0, bottom),
        ];
        let mut offsets = [rounding; 6];
        offsets[5] = 0.0;
        let inset = sdf::inset_polygon(&outline, &offsets);
        let body = RevolvedRegion::new(Polyline2::new(inset.iter().copied()));
        let body_extent = inset.iter().fold(Vec2::ZERO, |m, &p| m.max(p)) + Vec2::splat(rounding);

        let cavity_top = HEIGHT + 1.0;
        let cavity = RevolvedRegion::new(Polyline2::new([
            Vec2::new(0.0, bottom),
            Vec2::new(inner(bottom), bottom),
            Vec2::new(inner(cavity_top), cavity_top),
            Vec2::new(0.0, cavity_top),
        ]));

        let handle = (self.handles > 0).then(|| self.build_handle(unit, wall_h, bottom, &outer));
        Mug {
            design: self.clone(),
            wall,
            bottom,
            r0,
            r1,
            rounding,
            body,
            cavity,
            body_radius: body_extent.x,
            handle,
        }
    }

    fn build_handle(
        &self,
        unit: f32,
        wall_h: f32,
        bottom: f32,
        outer: &dyn Fn(f32) -> f32,
    ) -> Handle {
        let tube = self.tube_fraction * unit;
        let (half_in_plane, half_depth, corner) = match self.section {
            HandleSection::Round => (tube, tube, tube),
            HandleSection::Squarish {
                depth_ratio,
                corner,
            } => (
                tube,
                tube * depth_ratio,
                corner * tube.min(tube * depth_ratio),
            ),
        };
        // Clearances scale with the final size so they stay resolvable after normalisation.
        let margin = 0.02 * unit;
        let gap_min = 0.04 * unit;
        let blend_max = self.blend_ratio * tube;
        let y_c = self.handle_height * HEIGHT;
        // Vertical room: clear of the rim (and its blend) above and the floor below.
        let top_room = HEIGHT - 0.5 * wall_h - blend_max - half_in_plane - y_c;
        let bottom_room = y_c - half_in_plane - blend_max - (bottom + margin).max(0.08 * HEIGHT);
        let half_height_max = top_room.min(bottom_room);
        let half_height_min = 2.2 * half_in_plane + margin;
        let r_c = outer(y_c);
        // The centre line must cross the whole wall (so the handle joins it). Two handles each
        // stay on their side of the axis (so mirroring is exact); one may reach halfway across
        // the cavity, where the cavity cuts it away.
        let half_width_for = |gap: f32| 0.5 * (2.0 * half_in_plane + gap + wall_h) + margin;
        let half_width_cap = if self.handles == 2 {
            0.5 * (0.95 * r_c + gap_min)
        } else {
            0.5 * (1.5 * r_c + gap_min) - margin
        };
        let (half_width, half_height, corner_radius, gap);
        match self.path {
            HandlePath::Ring => {
                let lo = half_height_min.max(half_width_for(gap_min));
                let hi = half_height_max.min(half_width_cap).max(lo);
                let ring = lo + (hi - lo) * self.handle_size;
                // The widest gap the ring still spans, then the sampled share of it.
                let gap_hi = (2.0 * (ring - margin) - wall_h - 2.0 * half_in_plane).max(gap_min);
                gap = gap_min + (gap_hi - gap_min) * self.handle_gap * 0.8;
                half_width = ring;
                half_height = ring;
                corner_radius = ring;
            }
            HandlePath::RoundedRectangle {
                width_ratio,
                corner,
            } => {
                half_height = half_height_min
                    + (half_height_max - half_height_min).max(0.0) * self.handle_size;
                gap = gap_min + 0.12 * unit * self.handle_gap;
                let fits = half_width_for(gap);
                half_width = clamp_low(half_height * width_ratio, fits, half_width_cap.max(fits));
                corner_radius = corner * half_width.min(half_height);
            }
        }
        // The outermost centre-line point sits `gap + tube` beyond the wall at the handle's height.
        let centre = Vec2::new(r_c + half_in_plane + gap - half_width, y_c);
        Handle {
            centre,
            half_size: Vec2::new(half_width, half_height),
            corner_radius,
            half_in_plane,
            half_depth,
            section_corner: corner,
            blend: blend_max.min(0.5 * gap),
            gap,
        }
    }
}

/// A handle: a tube along a rounded-rectangle path in the XY plane.
#[derive(Debug, Clone)]
struct Handle {
    centre: Vec2,
    half_size: Vec2,
    corner_radius: f32,
    half_in_plane: f32,
    half_depth: f32,
    section_corner: f32,
    blend: f32,
    gap: f32,
}

impl Handle {
    fn signed_distance(&self, p: Vec3, round: bool) -> f32 {
        let along = sdf::rounded_rectangle(
            Vec2::new(p.x, p.y) - self.centre,
            self.half_size,
            self.corner_radius,
        );
        if round {
            Vec2::new(along, p.z).length() - self.half_in_plane
        } else {
            sdf::rounded_rectangle(
                Vec2::new(along, p.z),
                Vec2::new(self.half_in_plane, self.half_depth),
                self.section_corner,
            )
        }
    }

    fn bounds(&self) -> Aabb {
        let reach = self.half_size + Vec2::splat(self.half_in_plane);
        Aabb::new(
            Vec3::new(
                self.centre.x - reach.x,
                self.centre.y - reach.y,
                -self.half_depth,
            ),
            Vec3::new(
                self.centre.x + reach.x,
                self.centre.y + reach.y,
                self.half_depth,
            ),
        )
    }
}

/// A built mug in its raw frame.
#[derive(Debug, Clone)]
pub(super) struct Mug {
    design: MugDesign,
    wall: f32,
    bottom: f32,
    r0: f32,
    r1: f32,
    rounding: f32,
    body: RevolvedRegion,
    cavity: RevolvedRegion,
    body_radius: f32,
    handle: Option<Handle>,
}

impl Mug {
    #[inline]
    fn round_section(&self) -> bool {
        self.design.section == HandleSection::Round
    }
}

impl RawSolid for Mug {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let q = Vec2::new(Vec2::new(p.x, p.z).length(), p.y);
        let body = self.body.signed_distance(q) - self.rounding;
        let Some(handle) = &self.handle else {
            return body;
        };
        // Two handles are mirror images across the YZ plane, each on its own side.
        let hp = if self.design.handles == 2 {
            Vec3::new(p.x.abs(), p.y, p.z)
        } else {
            p
        };
        let with_handle = sdf::smooth_union(
            body,
            handle.signed_distance(hp, self.round_section()),
            handle.blend,
        );
        sdf::subtraction(with_handle, self.cavity.signed_distance(q))
    }

    fn raw_bounds(&self) -> Aabb {
        let r = self.body_radius;
        let body = Aabb::new(Vec3::new(-r, 0.0, -r), Vec3::new(r, HEIGHT, r));
        match &self.handle {
            None => body,
            Some(h) => {
                let b = h.bounds();
                let mirrored = Aabb::new(
                    Vec3::new(-b.max.x, b.min.y, b.min.z),
                    Vec3::new(-b.min.x, b.max.y, b.max.z),
                );
                let handles = if self.design.handles == 2 {
                    b.union(mirrored)
                } else {
                    b
                };
                // The blend needs points within `blend` of both parts, so only the wall at the
                // handle's heights takes part: its box is narrower than the whole body's when
                // the body is tapered, which keeps the bound tight.
                let (y_lo, y_hi) = (b.min.y - 2.0 * h.blend, b.max.y + 2.0 * h.blend);
                let outer = |y: f32| self.r0 + (self.r1 - self.r0) * y / HEIGHT;
                let r = outer(y_lo).max(outer(y_hi));
                let near = Aabb::new(Vec3::new(-r, y_lo, -r), Vec3::new(r, y_hi, r));
                body.union(sdf::smooth_union_bounds(near, handles, h.blend))
            }
        }
    }

    fn describe(&self, out: &mut ParameterWriter) {
        let d = &self.design;
        out.length("height", HEIGHT);
        out.length("bottom_radius", self.r0);
        out.length("top_radius", self.r1);
        out.variant(
            "body",
            if d.taper.is_some() {
                "tapered"
            } else {
                "straight"
            },
        );
        out.number("taper", self.r1 / self.r0);
        out.length("wall_thickness", self.wall);
        out.length("bottom_thickness", self.bottom);
        out.length("rim_rounding", self.rounding);
        out.count("handles", d.handles);
        if let Some(h) = &self.handle {
            out.variant(
                "handle_path",
                match d.path {
                    HandlePath::Ring => "ring",
                    HandlePath::RoundedRectangle { .. } => "rounded_rectangle",
                },
            );
            out.variant(
                "handle_section",
                if self.round_section() {
                    "round"
                } else {
                    "squarish"
                },
            );
            out.length("handle_centre_height", h.centre.y);
            out.length("handle_half_width", h.half_size.x);
            out.length("handle_half_height", h.half_size.y);
            out.length("handle_corner_radius", h.corner_radius);
            out.length("handle_gap", h.gap);
            out.length("handle_tube_half_width", h.half_in_plane);
            out.length("handle_tube_half_depth", h.half_depth);
            out.length("handle_blend", h.blend);
        }
    }

    #[cfg(test)]
    fn probes(&self) -> super::Probes {
        let y = 0.5 * HEIGHT;
        let slope = (self.r1 - self.r0) / HEIGHT;
        let wall_h = self.wall * (1.0 + slope * slope).sqrt();
        let wall_mid = self.r0 + slope * y - 0.5 * wall_h;
        let mut probes = super::Probes {
            inside: vec![
                Vec3::new(0.0, y, wall_mid),
                Vec3::new(0.0, y, -wall_mid),
                Vec3::new(0.0, 0.5 * self.bottom, 0.0),
            ],
            outside: vec![
                Vec3::new(0.0, 0.5 * (self.bottom + HEIGHT), 0.0),
                Vec3::new(0.0, HEIGHT + 0.05, 0.0),
                Vec3::new(0.0, -0.02, 0.0),
            ],
        };
        if let Some(h) = &self.handle {
            let outer = self.r0 + (self.r1 - self.r0) * h.centre.y / HEIGHT;
            probes
                .inside
                .push(Vec3::new(h.centre.x + h.half_size.x, h.centre.y, 0.0));
            probes
                .outside
                .push(Vec3::new(outer + 0.5 * h.gap, h.centre.y, 0.0));
            if self.design.handles == 2 {
                probes
                    .inside
                    .push(Vec3::new(-h.centre.x - h.half_size.x, h.centre.y, 0.0));
            }
        }
        probes
    }
}
