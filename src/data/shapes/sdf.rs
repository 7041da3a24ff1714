//! Signed distance primitives and operators, after Inigo Quilez's formulas.
//!
//! Conventions: negative inside, positive outside. Every primitive here is an exact Euclidean
//! distance, and every operator keeps the result 1-Lipschitz, so any value is a lower bound of the
//! distance to the surface: that is what lets marching cubes, occupancy and bound searches trust
//! the sign everywhere and the magnitude near the surface. Operators that are not exact (smooth
//! union, intersection, subtraction) still give the exact sign of the solid they define.
//!
//! Vertical primitives use Y as their axis; 2-D profiles of solids of revolution live in the
//! `(r, y)` half-plane with `r = length(p.xz)`.

use glam::{Mat3, Vec2, Vec3};

use crate::geometry::Aabb;

/// Sphere of `radius` at the origin.
pub fn sphere(p: Vec3, radius: f32) -> f32 {
    p.length() - radius
}

/// Axis-aligned box with half edge lengths `half`, centred at the origin.
pub fn cuboid(p: Vec3, half: Vec3) -> f32 {
    let q = p.abs() - half;
    q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
}

/// Box with half edge lengths `half` (the rounding included) whose edges are rounded with
/// `radius`; `radius` is clamped to the smallest half edge.
pub fn rounded_cuboid(p: Vec3, half: Vec3, radius: f32) -> f32 {
    let radius = radius.clamp(0.0, half.min_element());
    cuboid(p, half - Vec3::splat(radius)) - radius
}

/// Vertical cylinder of `radius`, from `y = -half_height` to `y = half_height`, flat caps.
pub fn capped_cylinder_y(p: Vec3, radius: f32, half_height: f32) -> f32 {
    extrude_y(Vec2::new(p.x, p.z).length() - radius, p.y, half_height)
}

/// Vertical cylinder of `radius` and half height `half_height` whose two circular edges are
/// rounded with `rounding` (clamped to fit).
pub fn rounded_cylinder_y(p: Vec3, radius: f32, half_height: f32, rounding: f32) -> f32 {
    let rounding = rounding.clamp(0.0, radius.min(half_height));
    let d = Vec2::new(
        Vec2::new(p.x, p.z).length() - radius + rounding,
        p.y.abs() - half_height + rounding,
    );
    d.max_element().min(0.0) + d.max(Vec2::ZERO).length() - rounding
}

/// Cylinder of `radius` around the segment `a`–`b`, with flat caps at both ends.
pub fn capped_cylinder(p: Vec3, a: Vec3, b: Vec3, radius: f32) -> f32 {
    let ba = b - a;
    let pa = p - a;
    let baba = ba.dot(ba);
    let paba = pa.dot(ba);
    let x = (pa * baba - ba * paba).length() - radius * baba;
    let y = (paba - baba * 0.5).abs() - baba * 0.5;
    let x2 = x * x;
    let y2 = y * y * baba;
    let d = if x.max(y) < 0.0 {
        -x2.min(y2)
    } else {
        (if x > 0.0 { x2 } else { 0.0 }) + (if y > 0.0 { y2 } else { 0.0 })
    };
    d.signum() * d.abs().sqrt() / baba
}

/// Capsule: all points within `radius` of the segment `a`–`b`.
pub fn capsule(p: Vec3, a: Vec3, b: Vec3, radius: f32) -> f32 {
    (p - closest_on_segment(p, a, b)).length() - radius
}

/// Torus around the Y axis: a tube of radius `minor` around the circle of radius `major` in the
/// XZ plane.
pub fn torus_y(p: Vec3, major: f32, minor: f32) -> f32 {
    Vec2::new(Vec2::new(p.x, p.z).length() - major, p.y).length() - minor
}

/// Torus segment (IQ's capped torus): the part of the torus of radii `major`, `minor` around the
/// Z axis (ring in the XY plane) within `half_angle` of the +Y direction, with round ends.
pub fn torus_segment(p: Vec3, half_angle: f32, major: f32, minor: f32) -> f32 {
    let (s, c) = half_angle.sin_cos();
    let q = Vec3::new(p.x.abs(), p.y, p.z);
    let k = if c * q.x > s * q.y {
        Vec2::new(q.x, q.y).dot(Vec2::new(s, c))
    } else {
        Vec2::new(q.x, q.y).length()
    };
    (q.dot(q) + major * major - 2.0 * major * k).max(0.0).sqrt() - minor
}

/// Round cone: a sphere of `radius_bottom` at the origin and one of `radius_top` at
/// `(0, height, 0)`, joined by their tangent cone. Needs `|radius_bottom - radius_top| < height`.
pub fn round_cone_y(p: Vec3, radius_bottom: f32, radius_top: f32, height: f32) -> f32 {
    let b = (radius_bottom - radius_top) / height;
    let a = (1.0 - b * b).max(0.0).sqrt();
    let q = Vec2::new(Vec2::new(p.x, p.z).length(), p.y);
    let k = q.dot(Vec2::new(-b, a));
    if k < 0.0 {
        q.length() - radius_bottom
    } else if k > a * height {
        (q - Vec2::new(0.0, height)).length() - radius_top
    } else {
        q.dot(Vec2::new(a, b)) - radius_bottom
    }
}

/// Tapered cylinder (IQ's capped cone) around the Y axis from `y = -half_height` (radius
/// `radius_bottom`) to `y = half_height` (radius `radius_top`), flat caps.
pub fn tapered_cylinder_y(p: Vec3, half_height: f32, radius_bottom: f32, radius_top: f32) -> f32 {
    let q = Vec2::new(Vec2::new(p.x, p.z).length(), p.y);
    let k1 = Vec2::new(radius_top, half_height);
    let k2 = Vec2::new(radius_top - radius_bottom, 2.0 * half_height);
    let cap_radius = if q.y < 0.0 { radius_bottom } else { radius_top };
    let ca = Vec2::new(q.x - q.x.min(cap_radius), q.y.abs() - half_height);
    let cb = q - k1 + k2 * ((k1 - q).dot(k2) / k2.dot(k2)).clamp(0.0, 1.0);
    let s = if cb.x < 0.0 && ca.y < 0.0 { -1.0 } else { 1.0 };
    s * ca.dot(ca).min(cb.dot(cb)).sqrt()
}

/// Closest point to `p` on the segment `a`–`b`.
pub fn closest_on_segment(p: Vec3, a: Vec3, b: Vec3) -> Vec3 {
    let ab = b - a;
    let len2 = ab.dot(ab);
    let h = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    a + ab * h
}

/// Extrudes a 2-D signed distance `section` (exact, measured in the XZ plane) along Y between
/// `-half_height` and `half_height`: exact for an exact section distance.
pub fn extrude_y(section: f32, y: f32, half_height: f32) -> f32 {
    let w = Vec2::new(section, y.abs() - half_height);
    w.max_element().min(0.0) + w.max(Vec2::ZERO).length()
}

/// Signed distance from `p` to a circle of `radius` at the origin.
pub fn circle(p: Vec2, radius: f32) -> f32 {
    p.length() - radius
}

/// Signed distance from `p` to an axis-aligned rectangle with half edge lengths `half`.
pub fn rectangle(p: Vec2, half: Vec2) -> f32 {
    let q = p.abs() - half;
    q.max(Vec2::ZERO).length() + q.max_element().min(0.0)
}

/// Signed distance from `p` to a rectangle with half edge lengths `half` (rounding included)
/// and corners rounded with `radius` (clamped to the smaller half edge).
pub fn rounded_rectangle(p: Vec2, half: Vec2, radius: f32) -> f32 {
    let radius = radius.clamp(0.0, half.min_element());
    rectangle(p, half - Vec2::splat(radius)) - radius
}

/// Squared distance from `p` to the segment `a`–`b`.
pub fn segment_distance_squared(p: Vec2, a: Vec2, b: Vec2) -> f32 {
    let pa = p - a;
    let ba = b - a;
    let len2 = ba.dot(ba);
    let h = if len2 > 0.0 {
        (pa.dot(ba) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (pa - ba * h).length_squared()
}

/// Union: the nearer of two solids.
pub fn union(a: f32, b: f32) -> f32 {
    a.min(b)
}

/// Smooth union (polynomial smooth minimum) with blend radius `k`: equals the union where the
/// two values differ by more than `k` and is at most `k / 4` below it elsewhere. Stays
/// 1-Lipschitz: its gradient is a convex combination of the two input gradients.
pub fn smooth_union(a: f32, b: f32, k: f32) -> f32 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Intersection of two solids.
pub fn intersection(a: f32, b: f32) -> f32 {
    a.max(b)
}

/// `a` with the solid `b` removed.
pub fn subtraction(a: f32, b: f32) -> f32 {
    a.max(-b)
}

/// Shell of half thickness `half_thickness` around the surface of `d`.
pub fn shell(d: f32, half_thickness: f32) -> f32 {
    d.abs() - half_thickness
}

/// The box of a smooth union of solids inside boxes `a` and `b` blended with radius `k`.
///
/// Where the two values differ by more than `k` the blend is the plain union, so the blend can
/// only add material within `k` of both solids, and never more than `k / 4` beyond either: the
/// result is the union of both boxes plus that narrow region. Exact whenever the blend region
/// lies inside the union box (the parts meet away from the extremes).
pub fn smooth_union_bounds(a: Aabb, b: Aabb, k: f32) -> Aabb {
    let union = a.union(b);
    let grow = |bx: Aabb, by: f32| Aabb::new(bx.min - Vec3::splat(by), bx.max + Vec3::splat(by));
    let (ga, gb, gu) = (grow(a, k), grow(b, k), grow(union, k * 0.25));
    let blend = Aabb::new(
        ga.min.max(gb.min).max(gu.min),
        ga.max.min(gb.max).min(gu.max),
    );
    if blend.is_empty() {
        union
    } else {
        union.union(blend)
    }
}

/// A rigid placement: a rotation and the position of the local origin in the parent frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Rotation from local to parent coordinates.
    pub rotation: Mat3,
    /// Position of the local origin in the parent frame.
    pub origin: Vec3,
}

impl Placement {
    /// A placement that only translates.
    pub fn at(origin: Vec3) -> Self {
        Self {
            rotation: Mat3::IDENTITY,
            origin,
        }
    }

    /// A placement rotated by `angle` (radians, right-handed) about the local X axis.
    pub fn rotated_x(origin: Vec3, angle: f32) -> Self {
        Self {
            rotation: Mat3::from_rotation_x(angle),
            origin,
        }
    }

    /// A parent-frame point in local coordinates (rotations preserve distances, so a local
    /// signed distance stays exact).
    pub fn to_local(&self, p: Vec3) -> Vec3 {
        self.rotation.transpose() * (p - self.origin)
    }

    /// A local point in parent coordinates.
    pub fn to_parent(&self, q: Vec3) -> Vec3 {
        self.rotation * q + self.origin
    }

    /// Parent-frame box of a local box grown by `radius` (a rounded box: its inner box plus
    /// the rounding): exact, from the eight transformed corners.
    pub fn box_bounds(&self, local: Aabb, radius: f32) -> Aabb {
        let corners = (0..8).map(|i| {
            let pick = |bit: usize, lo: f32, hi: f32| if i >> bit & 1 == 1 { hi } else { lo };
            self.to_parent(Vec3::new(
                pick(0, local.min.x, local.max.x),
                pick(1, local.min.y, local.max.y),
                pick(2, local.min.z, local.max.z),
            ))
        });
        let b = Aabb::from_points(corners);
        Aabb::new(b.min - Vec3::splat(radius), b.max + Vec3::splat(radius))
    }
}

/// One segment of a [`Polyline2`] with the data its distance query needs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment2 {
    start: Vec2,
    direction: Vec2,
    inverse_length_squared: f32,
}

/// Segments per culling group: a group is skipped when its box is farther than the best
/// distance found so far.
const GROUP_SIZE: usize = 6;

/// Polylines with up to this many groups visit them nearest first (a small insertion sort);
/// longer ones in order.
const SORTED_GROUPS: usize = 24;

/// An open polyline in the plane with a fast unsigned distance query (segments are grouped by
/// runs of [`GROUP_SIZE`] under bounding boxes, so far groups are skipped).
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline2 {
    points: Vec<Vec2>,
    segments: Vec<Segment2>,
    group_boxes: Vec<(Vec2, Vec2)>,
}

impl Polyline2 {
    /// The polyline through `points` in order (consecutive duplicates dropped).
    pub fn new(points: impl IntoIterator<Item = Vec2>) -> Self {
        let mut pts: Vec<Vec2> = Vec::new();
        for p in points {
            if pts.last().is_none_or(|&q| q.distance_squared(p) > 1e-14) {
                pts.push(p);
            }
        }
        let segments: Vec<Segment2> = pts
            .windows(2)
            .map(|w| {
                let direction = w[1] - w[0];
                let len2 = direction.length_squared();
                Segment2 {
                    start: w[0],
                    direction,
                    inverse_length_squared: if len2 > 0.0 { 1.0 / len2 } else { 0.0 },
                }
            })
            .collect();
        let group_boxes = segments
            .chunks(GROUP_SIZE)
            .map(|group| {
                group.iter().fold(
                    (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY)),
                    |(lo, hi), s| {
                        let end = s.start + s.direction;
                        (lo.min(s.start).min(end), hi.max(s.start).max(end))
                    },
                )
            })
            .collect();
        Self {
            points: pts,
            segments,
            group_boxes,
        }
    }

    /// The vertices.
    pub fn points(&self) -> &[Vec2] {
        &self.points
    }

    /// Squared distance from `p` to the polyline (infinite for fewer than two points).
    pub fn distance_squared(&self, p: Vec2) -> f32 {
        let mut best = f32::INFINITY;
        if self.segments.is_empty() {
            return self.points.first().map_or(best, |q| q.distance_squared(p));
        }
        let box_distance =
            |&(lo, hi): &(Vec2, Vec2)| (lo - p).max(p - hi).max(Vec2::ZERO).length_squared();
        if self.group_boxes.len() > SORTED_GROUPS {
            for (g, bx) in self.group_boxes.iter().enumerate() {
                if box_distance(bx) < best {
                    best = best.min(self.group_distance_squared(g, p));
                }
            }
            return best;
        }
        // Nearest groups first: the first one usually sets a distance that rules out the rest.
        let mut order = [(0.0f32, 0u8); SORTED_GROUPS];
        let n = self.group_boxes.len();
        for (g, bx) in self.group_boxes.iter().enumerate() {
            let d = box_distance(bx);
            let mut i = g;
            while i > 0 && order[i - 1].0 > d {
                order[i] = order[i - 1];
                i -= 1;
            }
            order[i] = (d, g as u8);
        }
        for &(d, g) in &order[..n] {
            if d >= best {
                break;
            }
            best = best.min(self.group_distance_squared(usize::from(g), p));
        }
        best
    }

    /// Squared distance from `p` to the segments of group `g`.
    #[inline]
    fn group_distance_squared(&self, g: usize, p: Vec2) -> f32 {
        let end = (g * GROUP_SIZE + GROUP_SIZE).min(self.segments.len());
        self.segments[g * GROUP_SIZE..end]
            .iter()
            .map(|s| {
                let pa = p - s.start;
                let h = (pa.dot(s.direction) * s.inverse_length_squared).clamp(0.0, 1.0);
                (pa - s.direction * h).length_squared()
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// Distance from `p` to the polyline.
    pub fn distance(&self, p: Vec2) -> f32 {
        self.distance_squared(p).sqrt()
    }

    /// Smallest box holding the vertices, as `(min, max)`.
    pub fn bounds(&self) -> (Vec2, Vec2) {
        self.points.iter().fold(
            (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
    }

    /// True when a ray from `p` towards +X crosses the polyline an odd number of times (each
    /// segment counted half-open in Y, so shared vertices count once).
    pub fn odd_crossings_right(&self, p: Vec2) -> bool {
        let mut odd = false;
        for w in self.points.windows(2) {
            let (a, b) = (w[0], w[1]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x {
                    odd = !odd;
                }
            }
        }
        odd
    }
}

/// A region of the `(r, y)` half-plane whose boundary runs from the axis (`r = 0`) around the
/// region and back to the axis; revolved about Y it is a solid of revolution.
///
/// The boundary segment on the axis is not a surface of the revolved solid, so distances are
/// measured to the polyline only, while the sign comes from the enclosed region: the revolved
/// signed distance is then exact (the nearest surface point of a solid of revolution lies in the
/// query's own half-plane).
#[derive(Debug, Clone, PartialEq)]
pub struct RevolvedRegion {
    boundary: Polyline2,
}

impl RevolvedRegion {
    /// The region bounded by `boundary` (first and last points on the axis, `r >= 0`) and the
    /// axis segment between them. The end points are snapped onto the axis, so rounding in
    /// their construction cannot tilt the closing segment.
    pub fn new(boundary: Polyline2) -> Self {
        let mut points = boundary.points;
        if let Some(first) = points.first_mut() {
            first.x = 0.0;
        }
        if let Some(last) = points.last_mut() {
            last.x = 0.0;
        }
        Self {
            boundary: Polyline2::new(points),
        }
    }

    /// Signed distance in the half-plane, `q = (r, y)` with `r >= 0`.
    ///
    /// Inside is decided by the crossings of a ray towards +R with the boundary alone: the
    /// closing segment lies on the axis, left of every query, so it is never crossed.
    pub fn signed_distance(&self, q: Vec2) -> f32 {
        let d = self.boundary.distance(q);
        if self.boundary.odd_crossings_right(q) {
            -d
        } else {
            d
        }
    }

    /// The boundary.
    pub fn boundary(&self) -> &Polyline2 {
        &self.boundary
    }
}

/// Offsets a polygon's edges inward: edge `i` (from `points[i]` to `points[i + 1]`, wrapping)
/// moves by `offsets[i]` along its inward normal, and each vertex becomes the intersection of
/// its two moved edges. `points` run counter-clockwise. Valid while no edge shrinks to nothing,
/// which the callers ensure by keeping offsets below half of every edge's neighbourhood.
pub fn inset_polygon(points: &[Vec2], offsets: &[f32]) -> Vec<Vec2> {
    let n = points.len();
    let line = |i: usize| {
        let a = points[i];
        let b = points[(i + 1) % n];
        let d = (b - a).normalize_or_zero();
        let inward = Vec2::new(-d.y, d.x);
        (a + inward * offsets[i], d)
    };
    (0..n)
        .map(|i| {
            let (p0, d0) = line((i + n - 1) % n);
            let (p1, d1) = line(i);
            let denom = d0.perp_dot(d1);
            if denom.abs() < 1e-9 {
                // Parallel neighbours: the vertex just moves with its edge.
                p1
            } else {
                let t = (p1 - p0).perp_dot(d1) / denom;
                p0 + d0 * t
            }
        })
        .collect()
}

/// Points of the cubic Bézier curve `p0 p1 p2 p3` at `count + 1` evenly spaced parameters.
pub fn cubic_bezier(p0: Vec2, p1: Vec2, p2: Vec2, p3: Vec2, count: usize) -> Vec<Vec2> {
    (0..=count)
        .map(|i| {
            let t = i as f32 / count.max(1) as f32;
            let u = 1.0 - t;
            p0 * (u * u * u) + p1 * (3.0 * u * u * t) + p2 * (3.0 * u * t * t) + p3 * (t * t * t)
        })
        .collect()
}

/// Points on the circular arc of `radius` around `centre` from angle `from` to `to` (radians),
/// `count + 1` of them.
pub fn arc(centre: Vec2, radius: f32, from: f32, to: f32, count: usize) -> Vec<Vec2> {
    (0..=count)
        .map(|i| {
            let a = from + (to - from) * i as f32 / count.max(1) as f32;
            centre + Vec2::new(a.cos(), a.sin()) * radius
        })
        .collect()
}

/// Monotone cubic interpolation (Fritsch–Carlson) of `values` over increasing `knots`: smooth,
/// and never overshoots between knots, so a radius profile cannot dip below its control radii.
pub fn monotone_cubic(knots: &[f32], values: &[f32], x: f32) -> f32 {
    let n = knots.len().min(values.len());
    if n == 0 {
        return 0.0;
    }
    if n == 1 || x <= knots[0] {
        return values[0];
    }
    if x >= knots[n - 1] {
        return values[n - 1];
    }
    let slope = |i: usize| (values[i + 1] - values[i]) / (knots[i + 1] - knots[i]);
    let tangent = |i: usize| {
        if i == 0 {
            slope(0)
        } else if i == n - 1 {
            slope(n - 2)
        } else {
            let (s0, s1) = (slope(i - 1), slope(i));
            if s0 * s1 <= 0.0 {
                0.0
            } else {
                // Weighted harmonic mean keeps the interpolant monotone on each interval.
                let (h0, h1) = (knots[i] - knots[i - 1], knots[i + 1] - knots[i]);
                let (w0, w1) = (2.0 * h1 + h0, h1 + 2.0 * h0);
                (w0 + w1) / (w0 / s0 + w1 / s1)
            }
        }
    };
    let i = knots.windows(2).position(|w| x < w[1]).unwrap_or(n - 2);
    let h = knots[i + 1] - knots[i];
    let t = (x - knots[i]) / h;
    let (m0, m1) = (tangent(i) * h, tangent(i + 1) * h);
    let (t2, t3) = (t * t, t * t * t);
    values[i] * (2.0 * t3 - 3.0 * t2 + 1.0)
        + m0 * (t3 - 2.0 * t2 + t)
        + values[i + 1] * (-2.0 * t3 + 3.0 * t2)
        + m1 * (t3 - t2)
}

/// Smoothstep from 0 at `edge0` to 1 at `edge1` (either order), clamped outside.
pub fn smoothstep(edge0: f32, edge1: f32, x: f32) -> f32 {
    if edge0 == edge1 {
        return if x < edge0 { 0.0 } else { 1.0 };
    }
    let t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_point(rng: &mut ChaCha8Rng, extent: f32) -> Vec3 {
        Vec3::new(
            rng.random_range(-extent..extent),
            rng.random_range(-extent..extent),
            rng.random_range(-extent..extent),
        )
    }

    /// Checks `|f(p) - f(q)| <= |p - q|` on random pairs, near and far apart.
    fn assert_lipschitz(name: &str, f: impl Fn(Vec3) -> f32) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for i in 0..4000 {
            let p = random_point(&mut rng, 1.5);
            let scale = [1e-3, 1e-2, 0.1, 1.0][i % 4];
            let q = p + random_point(&mut rng, scale);
            let (a, b) = (f(p), f(q));
            assert!(
                (a - b).abs() <= (p - q).length() * 1.0005 + 1e-6,
                "{name}: |f({p}) - f({q})| = |{a} - {b}| > {}",
                (p - q).length()
            );
        }
    }

    #[test]
    fn primitives_have_the_right_sign_and_value() {
        assert!((sphere(Vec3::new(0.0, 2.0, 0.0), 0.5) - 1.5).abs() < 1e-6);
        assert!((cuboid(Vec3::new(2.0, 0.0, 0.0), Vec3::ONE) - 1.0).abs() < 1e-6);
        assert!((cuboid(Vec3::ZERO, Vec3::new(1.0, 0.5, 2.0)) + 0.5).abs() < 1e-6);
        assert!((cuboid(Vec3::new(2.0, 2.0, 0.0), Vec3::ONE) - 2f32.sqrt()).abs() < 1e-6);
        let corner = Vec3::splat(1.0);
        assert!(rounded_cuboid(corner * 0.99, Vec3::ONE, 0.2) > 0.0);
        assert!(rounded_cuboid(Vec3::new(0.99, 0.0, 0.0), Vec3::ONE, 0.2) < 0.0);
        assert!((capped_cylinder_y(Vec3::new(0.0, 3.0, 0.0), 1.0, 1.0) - 2.0).abs() < 1e-6);
        assert!((capped_cylinder_y(Vec3::new(3.0, 0.0, 0.0), 1.0, 1.0) - 2.0).abs() < 1e-6);
        assert!((rounded_cylinder_y(Vec3::new(3.0, 0.0, 0.0), 1.0, 1.0, 0.3) - 2.0).abs() < 1e-6);
        let (a, b) = (Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
        assert!((capped_cylinder(Vec3::new(3.0, 0.0, 0.0), a, b, 1.0) - 2.0).abs() < 1e-5);
        assert!((capped_cylinder(Vec3::new(0.0, 3.0, 0.0), a, b, 1.0) - 2.0).abs() < 1e-5);
        assert!((capped_cylinder(Vec3::ZERO, a, b, 0.5) + 0.5).abs() < 1e-5);
        assert!((capsule(Vec3::new(0.0, 3.0, 0.0), a, b, 0.5) - 1.5).abs() < 1e-6);
        assert!((torus_y(Vec3::new(2.0, 0.0, 0.0), 2.0, 0.5) + 0.5).abs() < 1e-6);
        assert!((torus_y(Vec3::ZERO, 2.0, 0.5) - 1.5).abs() < 1e-6);
        // The segment keeps the top of the ring (around +Y) and drops the bottom.
        assert!(torus_segment(Vec3::new(0.0, 1.0, 0.0), 1.0, 1.0, 0.1) < 0.0);
        assert!(torus_segment(Vec3::new(0.0, -1.0, 0.0), 1.0, 1.0, 0.1) > 0.5);
        assert!((round_cone_y(Vec3::new(0.0, -2.0, 0.0), 1.0, 0.5, 2.0) - 1.0).abs() < 1e-6);
        assert!((round_cone_y(Vec3::new(0.0, 4.0, 0.0), 1.0, 0.5, 2.0) - 1.5).abs() < 1e-6);
        assert!((tapered_cylinder_y(Vec3::new(0.0, 3.0, 0.0), 1.0, 1.0, 0.5) - 2.0).abs() < 1e-6);
        assert!((tapered_cylinder_y(Vec3::new(2.0, -1.0, 0.0), 1.0, 1.0, 0.5) - 1.0).abs() < 1e-6);
        assert!(tapered_cylinder_y(Vec3::new(0.7, 0.9, 0.0), 1.0, 1.0, 0.5) > 0.0);
        assert!(tapered_cylinder_y(Vec3::new(0.9, -0.9, 0.0), 1.0, 1.0, 0.5) < 0.0);
    }

    #[test]
    fn primitives_and_operators_are_one_lipschitz() {
        let (a, b) = (Vec3::new(-0.3, -0.4, 0.1), Vec3::new(0.2, 0.6, -0.2));
        assert_lipschitz("sphere", |p| sphere(p, 0.4));
        assert_lipschitz("cuboid", |p| cuboid(p, Vec3::new(0.3, 0.2, 0.5)));
        assert_lipschitz("rounded", |p| {
            rounded_cuboid(p, Vec3::new(0.3, 0.2, 0.5), 0.1)
        });
        assert_lipschitz("cylinder", |p| capped_cylinder_y(p, 0.3, 0.4));
        assert_lipschitz("rounded cyl", |p| rounded_cylinder_y(p, 0.3, 0.4, 0.1));
        assert_lipschitz("capped", |p| capped_cylinder(p, a, b, 0.2));
        assert_lipschitz("capsule", |p| capsule(p, a, b, 0.2));
        assert_lipschitz("torus", |p| torus_y(p, 0.5, 0.1));
        assert_lipschitz("segment", |p| torus_segment(p, 2.0, 0.5, 0.1));
        assert_lipschitz("round cone", |p| round_cone_y(p, 0.3, 0.1, 0.6));
        assert_lipschitz("cone", |p| tapered_cylinder_y(p, 0.4, 0.3, 0.1));
        let s1 = |p: Vec3| sphere(p - Vec3::X * 0.3, 0.4);
        let s2 = |p: Vec3| cuboid(p + Vec3::X * 0.3, Vec3::splat(0.3));
        assert_lipschitz("smooth union", |p| smooth_union(s1(p), s2(p), 0.2));
        assert_lipschitz("intersection", |p| intersection(s1(p), s2(p)));
        assert_lipschitz("subtraction", |p| subtraction(s1(p), s2(p)));
        assert_lipschitz("shell", |p| shell(s1(p), 0.05));
    }

    #[test]
    fn smooth_union_stays_within_its_bounds() {
        let a = Aabb::new(Vec3::splat(-0.5), Vec3::new(0.0, 0.5, 0.5));
        let b = Aabb::new(Vec3::new(-0.1, -0.5, -0.5), Vec3::new(0.6, -0.3, 0.5));
        let k = 0.2;
        let bounds = smooth_union_bounds(a, b, k);
        let box_sdf = |p: Vec3, bx: Aabb| cuboid(p - bx.center(), bx.extent() * 0.5);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20000 {
            let p = random_point(&mut rng, 1.0);
            if smooth_union(box_sdf(p, a), box_sdf(p, b), k) < 0.0 {
                assert!(bounds.contains(p), "{p} outside {bounds:?}");
            }
        }
        // Far apart parts do not blend: the box is the plain union.
        let far = Aabb::new(Vec3::splat(2.0), Vec3::splat(3.0));
        assert_eq!(smooth_union_bounds(a, far, k), a.union(far));
    }

    #[test]
    fn polyline_distance_matches_brute_force() {
        let pts: Vec<Vec2> = (0..40)
            .map(|i| Vec2::new((i as f32 * 0.3).cos(), i as f32 * 0.05))
            .collect();
        let line = Polyline2::new(pts.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..2000 {
            let p = Vec2::new(rng.random_range(-2.0..2.0), rng.random_range(-1.0..3.0));
            let brute = pts
                .windows(2)
                .map(|w| segment_distance_squared(p, w[0], w[1]))
                .fold(f32::INFINITY, f32::min);
            assert!((line.distance_squared(p) - brute).abs() < 1e-6);
        }
    }

    #[test]
    fn revolved_region_is_an_exact_cylinder() {
        // Boundary of the rectangle r <= 1, 0 <= y <= 2, from the axis and back to it.
        let boundary = Polyline2::new([
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 2.0),
            Vec2::new(0.0, 2.0),
        ]);
        let region = RevolvedRegion::new(boundary);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..2000 {
            let p = random_point(&mut rng, 2.0) + Vec3::Y;
            let q = Vec2::new(Vec2::new(p.x, p.z).length(), p.y);
            let expected = capped_cylinder_y(p - Vec3::Y, 1.0, 1.0);
            assert!((region.signed_distance(q) - expected).abs() < 1e-5, "{p}");
        }
    }

    #[test]
    fn revolved_region_is_inside_on_the_axis_despite_rounding() {
        // End points a rounding error off the axis must not flip the sign on the axis itself.
        let boundary = Polyline2::new([
            Vec2::new(3e-8, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(-2e-8, 1.0),
        ]);
        let region = RevolvedRegion::new(boundary);
        for i in 1..100 {
            let y = i as f32 / 100.0;
            assert!(region.signed_distance(Vec2::new(0.0, y)) < 0.0, "{y}");
        }
        assert!(region.signed_distance(Vec2::new(0.0, 1.5)) > 0.0);
    }

    #[test]
    fn inset_polygon_moves_edges_inward() {
        let square = [Vec2::ZERO, Vec2::X, Vec2::ONE, Vec2::Y];
        let inset = inset_polygon(&square, &[0.1, 0.1, 0.1, 0.0]);
        let expected = [
            Vec2::new(0.0, 0.1),
            Vec2::new(0.9, 0.1),
            Vec2::new(0.9, 0.9),
            Vec2::new(0.0, 0.9),
        ];
        for (got, want) in inset.iter().zip(expected) {
            assert!(got.distance(want) < 1e-6, "{got} != {want}");
        }
    }

    #[test]
    fn monotone_cubic_interpolates_without_overshoot() {
        let knots = [0.0, 1.0, 2.0, 3.0];
        let values = [1.0, 2.0, 2.0, 0.5];
        for (k, v) in knots.iter().zip(values) {
            assert!((monotone_cubic(&knots, &values, *k) - v).abs() < 1e-6);
        }
        for i in 0..=300 {
            let x = i as f32 * 0.01;
            let y = monotone_cubic(&knots, &values, x);
            assert!((0.5 - 1e-6..=2.0 + 1e-6).contains(&y), "{x}: {y}");
        }
        assert!((smoothstep(0.0, 2.0, 1.0) - 0.5).abs() < 1e-6);
        assert_eq!(smoothstep(2.0, 0.0, 3.0), 0.0);
    }
}
