//! Per-triangle primitives: the signed solid angle a triangle subtends and the closest point on it.

use glam::{DVec3, Vec3};

/// Signed solid angle (steradians) that triangle `abc` subtends at `q`, positive when `q` sees the
/// triangle's back, i.e. when `q` lies on the side its counter-clockwise normal points away from.
///
/// Van Oosterom–Strackee: `tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (a·c)|b| + (b·c)|a|)` with
/// the corners taken relative to `q`. A `q` exactly in the triangle's plane (numerator ±0) gets 0:
/// off the triangle that is the true value, and on it (where the angle jumps from +2π to −2π, and
/// `atan2` would pick either by the sign of a rounded zero) it is the principal value, the mean of
/// both sides. So a point on a closed surface gets the fraction of space the solid's interior
/// angle covers there (½ on a face), and nothing divides by zero at corners or edges.
pub(super) fn solid_angle(q: Vec3, [a, b, c]: &[Vec3; 3]) -> f32 {
    let (a, b, c) = (*a - q, *b - q, *c - q);
    let numerator = a.dot(b.cross(c));
    if numerator == 0.0 {
        return 0.0;
    }
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let denominator = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * atan2(numerator, denominator)
}

/// `y.atan2(x)` to about 2 ulp (2.4e-7 rad), some 3× faster than the library's: Cephes'
/// single-precision arctangent of `|y/x|`, range-reduced to at most tan(π/8) and a degree-9 odd
/// polynomial, then placed in its quadrant. The leaves' exact sums spend most of their time here.
/// `y = ±0` is never passed (the caller returns first), so the signs of zero that separate ±π on
/// the negative x axis do not matter.
#[inline]
pub(super) fn atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    let t = (y / x).abs();
    let (base, reduced) = if t > 2.414_213_6 {
        // tan(3π/8) < t: atan t = π/2 − atan(1/t). Also catches t = ∞ (x = ±0).
        (FRAC_PI_2, -1.0 / t)
    } else if t > 0.414_213_57 {
        // tan(π/8) < t: atan t = π/4 + atan((t − 1)/(t + 1)).
        (FRAC_PI_4, (t - 1.0) / (t + 1.0))
    } else {
        (0.0, t)
    };
    let z = reduced * reduced;
    let odd = ((8.053_744_5e-2 * z - 1.387_768_6e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1;
    let first_quadrant = base + odd * z * reduced + reduced;
    let magnitude = if x.is_sign_positive() {
        first_quadrant
    } else {
        PI - first_quadrant
    };
    magnitude.copysign(y)
}

/// [`solid_angle`] in double precision, for the brute-force reference evaluation.
pub(super) fn solid_angle_f64(q: DVec3, [a, b, c]: &[Vec3; 3]) -> f64 {
    let (a, b, c) = (a.as_dvec3() - q, b.as_dvec3() - q, c.as_dvec3() - q);
    let numerator = a.dot(b.cross(c));
    if numerator == 0.0 {
        return 0.0;
    }
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let denominator = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * numerator.atan2(denominator)
}

/// Closest point to `p` on segment `ab` (a point when `a == b`).
fn closest_on_segment(p: Vec3, a: Vec3, b: Vec3) -> Vec3 {
    let ab = b - a;
    let length_sq = ab.length_squared();
    if length_sq <= 0.0 {
        return a;
    }
    let t = ((p - a).dot(ab) / length_sq).clamp(0.0, 1.0);
    a + ab * t
}

/// Closest point to `p` on triangle `abc` (Ericson, *Real-Time Collision Detection* §5.1.5).
///
/// Triangles too thin for the barycentric solve (whose denominator is the squared doubled area)
/// are treated as their three edges, so degenerate input never divides by zero.
pub(super) fn closest_point_on_triangle(p: Vec3, [a, b, c]: &[Vec3; 3]) -> Vec3 {
    let (a, b, c) = (*a, *b, *c);
    let ab = b - a;
    let ac = c - a;
    let doubled_area_sq = ab.cross(ac).length_squared();
    // In f32 the cross product of nearly parallel edges carries an error of about
    // ε·|ab|·|ac|; below ~1e-6 of the edge product the barycentric solve is noise.
    if doubled_area_sq <= 1e-12 * ab.length_squared() * ac.length_squared() {
        return [closest_on_segment(p, b, c), closest_on_segment(p, c, a)]
            .into_iter()
            .fold(closest_on_segment(p, a, b), |best, candidate| {
                if p.distance_squared(candidate) < p.distance_squared(best) {
                    candidate
                } else {
                    best
                }
            });
    }

    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let inverse = 1.0 / (va + vb + vc);
    a + ab * (vb * inverse) + ac * (vc * inverse)
}
