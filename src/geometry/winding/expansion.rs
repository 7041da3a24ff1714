//! The far-field expansion of a node's winding number: the Taylor series of Barill et al. 2018
//! ("Fast winding numbers for soups and clouds"), carried two orders further than their paper.
//!
//! A triangle set's solid angle at `q` is `Ω(q) = ∫ F(x − q)·n dA` with `F(r) = r/|r|³ = −∇(1/|r|)`.
//! Expanding `F` about the set's area-weighted centroid `p̃`, with `r = p̃ − q` and `y = x − p̃`,
//! gives `Ω ≈ Σ_{m=0..4} (−1/m!) ∂^m ∂_k (1/|r|) · ∫ y^⊗m n_k dA`: the dipole `∫ n` (m = 0), then
//! the moments `S = ∫ y nᵀ`, `M_k = ∫ y⊗y n_k`, `Q_k = ∫ y⊗y⊗y n_k` and `R_k = ∫ y^⊗4 n_k`.
//!
//! Barill et al. stop after `M`, leaving an `O(|r|⁻⁵)` remainder. At their opening distance (β = 2)
//! that misses the brief's 1e-3 by far: the module tests measured a worst |fast − exact| of 5e-3
//! on an icosphere and 1.3e-2 on a 30k-triangle mug, and reaching 1e-3 on the mug took β ≈ 5
//! (25 µs per query against 7.5 µs now). Adding `Q` alone does not fix it: for a cap seen from its
//! concave side that term overshoots, and the next, "face-on" `R` term is what is missing. With `R`
//! too the remainder is `O(|r|⁻⁷)` and the worst error at β = 2.5 is about 4e-4 on every test mesh.
//!
//! For flat triangles every moment is an exact integral: second and third moments from the
//! corners in closed form, fourth moments from a six-point rule exact to degree 4, all in `f64`.
//! Leaves take them from their triangles and inner nodes shift and add their children's. The
//! derivatives of `1/|r|` are polynomials in `r` over odd powers of `|r|`; multiplying each
//! order's lower-degree parts by powers of `|r|²` makes it one homogeneous polynomial `H_d(r)` over
//! `|r|^(2d+1)`, so a node's value is five dot products with the monomials of `r`, summed by
//! Horner's rule in `1/|r|²`.

use std::ops::{Add, AddAssign, Mul};

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use super::bvh::Bvh;

/// Sorted index pairs over (x, y, z): the monomials `xx, xy, xz, yy, yz, zz`.
const PAIRS: [[usize; 2]; 6] = [[0, 0], [0, 1], [0, 2], [1, 1], [1, 2], [2, 2]];

/// Sorted index triples: the monomials `xxx, xxy, xxz, xyy, xyz, xzz, yyy, yyz, yzz, zzz`.
const TRIPLES: [[usize; 3]; 10] = [
    [0, 0, 0],
    [0, 0, 1],
    [0, 0, 2],
    [0, 1, 1],
    [0, 1, 2],
    [0, 2, 2],
    [1, 1, 1],
    [1, 1, 2],
    [1, 2, 2],
    [2, 2, 2],
];

/// Sorted index quadruples: the 15 monomials of degree 4, in the same lexicographic order.
const QUADRUPLES: [[usize; 4]; 15] = [
    [0, 0, 0, 0],
    [0, 0, 0, 1],
    [0, 0, 0, 2],
    [0, 0, 1, 1],
    [0, 0, 1, 2],
    [0, 0, 2, 2],
    [0, 1, 1, 1],
    [0, 1, 1, 2],
    [0, 1, 2, 2],
    [0, 2, 2, 2],
    [1, 1, 1, 1],
    [1, 1, 1, 2],
    [1, 1, 2, 2],
    [1, 2, 2, 2],
    [2, 2, 2, 2],
];

/// Strength-4 six-point rule on a triangle (Dunavant 1985): barycentric points and weights that
/// sum to 1, exact for every polynomial of degree 4 or less.
const QUADRATURE: [([f64; 3], f64); 6] = [
    (
        [0.108103018168070, 0.445948490915965, 0.445948490915965],
        0.223381589678011,
    ),
    (
        [0.445948490915965, 0.108103018168070, 0.445948490915965],
        0.223381589678011,
    ),
    (
        [0.445948490915965, 0.445948490915965, 0.108103018168070],
        0.223381589678011,
    ),
    (
        [0.816847572980459, 0.091576213509771, 0.091576213509771],
        0.109951743655322,
    ),
    (
        [0.091576213509771, 0.816847572980459, 0.091576213509771],
        0.109951743655322,
    ),
    (
        [0.091576213509771, 0.091576213509771, 0.816847572980459],
        0.109951743655322,
    ),
];

/// Position of a monomial, given by its variable indices in any order, in the lexicographic
/// tables above.
fn slot(indices: &[usize]) -> usize {
    let ones = indices.iter().filter(|&&i| i == 1).count();
    let twos = indices.iter().filter(|&&i| i == 2).count();
    rank(ones, twos)
}

/// Position, among the monomials of its degree, of the one with `ones` y's and `twos` z's (the
/// rest x's): lexicographic order sorts by the x count, then the y count, both descending, which
/// puts it at `(ones + twos)(ones + twos + 1)/2 + twos`.
fn rank(ones: usize, twos: usize) -> usize {
    let tail = ones + twos;
    tail * (tail + 1) / 2 + twos
}

/// How many orderings a sorted index tuple has: `D!/(a!·b!·c!)` for its counts of 0, 1 and 2.
fn orderings(indices: &[usize]) -> f64 {
    let factorial = |n: usize| (1..=n).product::<usize>() as f64;
    let count = |axis: usize| indices.iter().filter(|&&i| i == axis).count();
    factorial(indices.len()) / (factorial(count(0)) * factorial(count(1)) * factorial(count(2)))
}

/// What the traversal reads for every node it reaches: where the expansion may be used, and where
/// to go otherwise. 24 bytes, so opening a node touches far less memory than evaluating one.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct WindingNode {
    /// Expansion centre: the area-weighted centroid of the node's triangles.
    pub center: Vec3,
    /// `(β · radius)²`, radius measured from `center` to the farthest corner: queries farther
    /// than this use the expansion.
    pub far_distance_sq: f32,
    /// Left child (the right one follows) for inner nodes, first triangle for leaves.
    pub link: u32,
    /// Triangle count for leaves, 0 for inner nodes.
    pub leaf_count: u32,
}

/// Where each order's moments start in [`Moments::terms`]: order `m` has one entry per sorted
/// index tuple of degree `m` (1, 3, 6, 10, 15 of them).
const ORDER_START: [usize; 6] = [0, 1, 4, 10, 20, 35];

/// Number of moment entries over orders 0 to 4.
const TERMS: usize = ORDER_START[5];

/// Sorted index tuples of every degree 0..=4, each as (degree, indices padded with 0).
fn tuples() -> impl Iterator<Item = (usize, [usize; 4])> {
    std::iter::once((0, [0; 4]))
        .chain((0..3).map(|axis| (1, [axis, 0, 0, 0])))
        .chain(PAIRS.iter().map(|t| (2, [t[0], t[1], 0, 0])))
        .chain(TRIPLES.iter().map(|t| (3, [t[0], t[1], t[2], 0])))
        .chain(QUADRUPLES.iter().map(|&t| (4, t)))
}

/// Flat index in [`Moments::terms`] of the tuple `indices` (in any order).
fn term_index(indices: &[usize]) -> usize {
    ORDER_START[indices.len()] + slot(indices)
}

/// How moving the centre rewrites the moments: with `y' = y + d`, `∫ Π_p y'_{t_p} n_k` is a sum
/// over the subsets of the positions of `t` that stay `y` indices, the others contributing
/// components of `d`. Each entry is one (target term, source term, monomial of `d`) of that sum,
/// all three as flat indices; worked out once per build so a shift is a run of multiply-adds.
struct ShiftPlan {
    entries: Vec<(usize, usize, usize)>,
}

impl ShiftPlan {
    fn new() -> Self {
        let mut entries = Vec::new();
        for (degree, tuple) in tuples() {
            let tuple = &tuple[..degree];
            for mask in 0..1u32 << degree {
                let (mut kept, mut dropped) = (Vec::new(), Vec::new());
                for (position, &axis) in tuple.iter().enumerate() {
                    if mask & (1 << position) != 0 {
                        kept.push(axis);
                    } else {
                        dropped.push(axis);
                    }
                }
                entries.push((term_index(tuple), term_index(&kept), term_index(&dropped)));
            }
        }
        Self { entries }
    }
}

/// Moments of a triangle set about a centre, in `f64`: the integrals the series needs, with the
/// area vector `n dA` (area × unit normal) so every one is exact for flat triangles.
#[derive(Debug, Clone, Copy)]
struct Moments {
    /// Total area.
    area: f64,
    /// `Σ area · centroid` in absolute coordinates, to find a parent's centre from its children.
    area_weighted_centroid: DVec3,
    /// `terms[term_index(t)][k] = ∫ Π_p y_{t_p} n_k` for every sorted tuple `t` of degree 0..=4:
    /// `N`, then `S`, `M`, `Q` and `R`.
    terms: [[f64; 3]; TERMS],
}

impl Default for Moments {
    fn default() -> Self {
        Self {
            area: 0.0,
            area_weighted_centroid: DVec3::ZERO,
            terms: [[0.0; 3]; TERMS],
        }
    }
}

impl Moments {
    /// Moments of one triangle whose corners are given relative to the centre.
    fn of_triangle([a, b, c]: [DVec3; 3], absolute_centroid: DVec3) -> Self {
        let corners = [a, b, c];
        let n = 0.5 * (b - a).cross(c - a);
        let area = n.length();
        let sum = a + b + c;
        let centroid = sum / 3.0;
        let mut moments = Moments {
            area,
            area_weighted_centroid: area * absolute_centroid,
            ..Default::default()
        };
        let mut set = |indices: &[usize], per_area: f64| {
            moments.terms[term_index(indices)] = (per_area * n).to_array();
        };
        set(&[], 1.0);
        for j in 0..3 {
            set(&[j], centroid[j]);
        }
        // Over a flat triangle the barycentric integrals give, with s the corner sum,
        // ∫ y_i y_j = (area/12)(Σ_v v_i v_j + s_i s_j) and
        // ∫ y_i y_j y_l = (area/60)(s_i s_j s_l + Σ_v (v_i v_j s_l + v_i s_j v_l + s_i v_j v_l
        // + 2 v_i v_j v_l)); the area is in `n`.
        for pair @ &[i, j] in &PAIRS {
            let second =
                (corners.iter().map(|v| v[i] * v[j]).sum::<f64>() + sum[i] * sum[j]) / 12.0;
            set(pair, second);
        }
        for triple @ &[i, j, l] in &TRIPLES {
            let corner_terms: f64 = corners
                .iter()
                .map(|v| {
                    v[i] * v[j] * sum[l]
                        + v[i] * sum[j] * v[l]
                        + sum[i] * v[j] * v[l]
                        + 2.0 * v[i] * v[j] * v[l]
                })
                .sum();
            set(triple, (sum[i] * sum[j] * sum[l] + corner_terms) / 60.0);
        }
        let mut fourth = [0.0f64; 15];
        for (barycentric, weight) in QUADRATURE {
            let y = a * barycentric[0] + b * barycentric[1] + c * barycentric[2];
            for (slot, &[i, j, l, m]) in QUADRUPLES.iter().enumerate() {
                fourth[slot] += weight * y[i] * y[j] * y[l] * y[m];
            }
        }
        for (quadruple, value) in QUADRUPLES.iter().zip(fourth) {
            set(quadruple, value);
        }
        moments
    }

    /// Moments of `triangles` about their area-weighted centroid (the middle of their corners'
    /// box when they have no area), and that centre.
    fn of_triangles(triangles: &[[Vec3; 3]]) -> (DVec3, Self) {
        let mut area = 0.0f64;
        let mut weighted = DVec3::ZERO;
        let (mut low, mut high) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for corners in triangles {
            let [a, b, c] = corners.map(|v| v.as_dvec3());
            let triangle_area = 0.5 * (b - a).cross(c - a).length();
            area += triangle_area;
            weighted += triangle_area * (a + b + c) / 3.0;
            for v in [a, b, c] {
                (low, high) = (low.min(v), high.max(v));
            }
        }
        let center = if area > 0.0 {
            weighted / area
        } else if triangles.is_empty() {
            DVec3::ZERO
        } else {
            (low + high) * 0.5
        };
        let mut moments = Moments::default();
        for corners in triangles {
            let absolute = corners.map(|v| v.as_dvec3());
            let centroid = (absolute[0] + absolute[1] + absolute[2]) / 3.0;
            moments.add(&Moments::of_triangle(
                absolute.map(|v| v - center),
                centroid,
            ));
        }
        (center, moments)
    }

    /// Adds moments taken about the same centre.
    fn add(&mut self, other: &Moments) {
        self.area += other.area;
        self.area_weighted_centroid += other.area_weighted_centroid;
        for (mine, theirs) in self.terms.iter_mut().zip(&other.terms) {
            for k in 0..3 {
                mine[k] += theirs[k];
            }
        }
    }

    /// The same moments about a centre `offset` away from this one's (`offset = old − new`).
    fn shifted(&self, offset: DVec3, plan: &ShiftPlan) -> Moments {
        let mut offset_monomials = [0.0f64; TERMS];
        for (degree, tuple) in tuples() {
            let tuple = &tuple[..degree];
            offset_monomials[term_index(tuple)] = tuple.iter().map(|&axis| offset[axis]).product();
        }
        let mut moved = Moments {
            area: self.area,
            area_weighted_centroid: self.area_weighted_centroid,
            ..Default::default()
        };
        for &(target, source, monomial) in &plan.entries {
            let factor = offset_monomials[monomial];
            for k in 0..3 {
                moved.terms[target][k] += factor * self.terms[source][k];
            }
        }
        moved
    }

    /// `∫ Π y_{indices} n_k`, indices in any order.
    fn at(&self, k: usize, indices: &[usize]) -> f64 {
        self.terms[term_index(indices)][k]
    }

    /// The series' coefficients: each moment contracted with `−(1/m!) ∂^m ∂_k (1/|r|)`.
    ///
    /// Written out with `r = centre − q` (so `Ω ≈ Σ` of the lines below):
    /// - `N`: `N·r/|r|³`;
    /// - `S`: `tr S/|r|³ − 3 rᵀSr/|r|⁵`;
    /// - `M`: `−(3/2)(2u + v)·r/|r|⁵ + (15/2) Σ_k r_k rᵀM_k r/|r|⁷`, with `u_i = Σ_j M_j,ij` and
    ///   `v_k = tr M_k`;
    /// - `Q`: `−½(tr A + 2 tr B)/|r|⁵ + (15/2) rᵀ(A + B)r/|r|⁷ − (35/2) Σ_k r_k Q_k[r,r,r]/|r|⁹`,
    ///   with `A_lk = Σ_i Q_k,iil` and `B_jl = Σ_i Q_i,ijl`;
    /// - `R`: `(5/8)(3U₁ + 12U₂)·r/|r|⁷ − (35/8)(6T₁ + 4T₂)/|r|⁹ + (315/8) Σ_k r_k R_k[r,r,r,r]/|r|¹¹`,
    ///   with `U₁ = ∫|y|⁴n`, `U₂ = ∫|y|²(y·n)y`, `T₁ = Σ R_k,iilm r_l r_m r_k` and
    ///   `T₂ = Σ R_x,ijlx r_i r_j r_l`.
    ///
    /// They follow from `∂^n(1/|r|) = Σ_j c_{n,j} (δ^⊗j ⊗ r^⊗(n−2j))/|r|^(2n−2j+1)` (symmetrised,
    /// `c = −1, 3, −15, 105, −945` for the pure `r` part of n = 1..5) contracted with each moment;
    /// the module test `expansion_matches_the_series_through_the_fifth_term` checks them.
    fn coefficients(&self) -> Coefficients<f64> {
        let s_at = |j: usize, k: usize| self.terms[term_index(&[j])][k];
        let m_at = |k: usize, i: usize, j: usize| self.at(k, &[i, j]);
        let q_at = |k: usize, i: usize, j: usize, l: usize| self.at(k, &[i, j, l]);
        let r_at = |k: usize, i: usize, j: usize, l: usize, x: usize| self.at(k, &[i, j, l, x]);

        let mut inv5_quadratic = [0.0f64; 6];
        let mut inv7_quadratic = [0.0f64; 6];
        let mut inv7_linear = [0.0f64; 3];
        let mut inv9_cubic = [0.0f64; 10];
        let (mut u, mut v) = (DVec3::ZERO, DVec3::ZERO);
        let mut traces = 0.0f64;
        for i in 0..3 {
            let (mut u1, mut u2) = (0.0, 0.0);
            for j in 0..3 {
                let a_ij = (0..3).map(|x| q_at(j, x, x, i)).sum::<f64>();
                let b_ij = (0..3).map(|x| q_at(x, x, i, j)).sum::<f64>();
                inv5_quadratic[slot(&[i, j])] += -3.0 * s_at(i, j);
                inv7_quadratic[slot(&[i, j])] += 7.5 * (a_ij + b_ij);
                u[i] += m_at(j, i, j);
                if i == j {
                    v[i] += (0..3).map(|x| m_at(i, x, x)).sum::<f64>();
                    traces += a_ij + 2.0 * b_ij;
                }
                for x in 0..3 {
                    u1 += r_at(i, j, j, x, x);
                    u2 += r_at(x, i, j, j, x);
                }
                for l in 0..3 {
                    // T₁ with (i, j, l) as its (l, m, k), T₂ with them as its (i, j, l).
                    let t1 = (0..3).map(|x| r_at(l, x, x, i, j)).sum::<f64>();
                    let t2 = (0..3).map(|x| r_at(x, i, j, l, x)).sum::<f64>();
                    inv9_cubic[slot(&[i, j, l])] += -4.375 * (6.0 * t1 + 4.0 * t2);
                }
            }
            inv7_linear[i] = 0.625 * (3.0 * u1 + 12.0 * u2);
        }
        // The full contractions Σ_{all index orders} moment · monomial visit each sorted moment
        // slot once per ordering of its indices.
        let mut inv7_cubic = [0.0f64; 10];
        for pair in &PAIRS {
            for k in 0..3 {
                inv7_cubic[slot(&[pair[0], pair[1], k])] +=
                    7.5 * orderings(pair) * m_at(k, pair[0], pair[1]);
            }
        }
        let mut inv9_quartic = [0.0f64; 15];
        for t in &TRIPLES {
            for k in 0..3 {
                inv9_quartic[slot(&[t[0], t[1], t[2], k])] +=
                    -17.5 * orderings(t) * q_at(k, t[0], t[1], t[2]);
            }
        }
        let mut inv11_quintic = [0.0f64; 21];
        for t in &QUADRUPLES {
            for k in 0..3 {
                inv11_quintic[slot(&[t[0], t[1], t[2], t[3], k])] +=
                    39.375 * orderings(t) * r_at(k, t[0], t[1], t[2], t[3]);
            }
        }
        // Multiplying the lower-degree parts by |r|² (= x² + y² + z²) as often as needed makes
        // each order of the series one homogeneous polynomial over a single power of 1/|r|.
        let trace_s = s_at(0, 0) + s_at(1, 1) + s_at(2, 2);
        let inv5_linear = (-1.5 * (2.0 * u + v)).to_array();
        let inv5_constant = -0.5 * traces;
        let mut order2 = inv5_quadratic;
        add_times_r_squared(&mut order2, &[trace_s], 0, 1);
        let mut order3 = inv7_cubic;
        add_times_r_squared(&mut order3, &inv5_linear, 1, 1);
        let mut order4 = inv9_quartic;
        add_times_r_squared(&mut order4, &inv7_quadratic, 2, 1);
        add_times_r_squared(&mut order4, &[inv5_constant], 0, 2);
        let mut order5 = inv11_quintic;
        add_times_r_squared(&mut order5, &inv9_cubic, 3, 1);
        add_times_r_squared(&mut order5, &inv7_linear, 1, 2);
        Coefficients {
            order1: self.terms[0],
            order2,
            order3,
            order4,
            order5,
        }
    }
}

/// Adds `|r|^(2·times) · p(r)` to the homogeneous polynomial `into`, `p` being of degree
/// `degree` with coefficients over the sorted tuples of that degree.
fn add_times_r_squared(into: &mut [f64], p: &[f64], degree: usize, times: u32) {
    let sorted_tuples = tuples().filter(|&(d, _)| d == degree);
    for ((_, tuple), &value) in sorted_tuples.zip(p) {
        let ones = tuple[..degree].iter().filter(|&&i| i == 1).count();
        let twos = tuple[..degree].iter().filter(|&&i| i == 2).count();
        // |r|^(2·times) = Σ over `times` axes a of Π x_a²: each factor adds two of one index.
        for choice in 0..3usize.pow(times) {
            let (mut more_ones, mut more_twos, mut rest) = (0, 0, choice);
            for _ in 0..times {
                match rest % 3 {
                    1 => more_ones += 2,
                    2 => more_twos += 2,
                    _ => {}
                }
                rest /= 3;
            }
            into[rank(ones + more_ones, twos + more_twos)] += value;
        }
    }
}

/// Acceptance data and expansion of every node of `bvh`, in node order.
///
/// Leaves take their moments from their triangles; inner nodes (whose children always come after
/// them in the array) shift and add their children's, so each triangle's moments are computed
/// once rather than once per level. Radii are measured exactly, from each node's corners.
pub(super) fn expansions(bvh: &Bvh, beta: f32) -> (Vec<WindingNode>, Vec<Expansion>) {
    let nodes = &bvh.nodes;
    let range = |index: usize| {
        let node = &nodes[index];
        node.first as usize..(node.first + node.count) as usize
    };
    let plan = ShiftPlan::new();
    let mut moments: Vec<(DVec3, Moments)> = (0..nodes.len())
        .into_par_iter()
        .map(|index| {
            if nodes[index].is_leaf() {
                Moments::of_triangles(&bvh.triangles[range(index)])
            } else {
                (DVec3::ZERO, Moments::default())
            }
        })
        .collect();
    for index in (0..nodes.len()).rev() {
        let node = &nodes[index];
        if node.is_leaf() {
            continue;
        }
        let (left_center, left) = moments[node.left as usize];
        let (right_center, right) = moments[node.left as usize + 1];
        let area = left.area + right.area;
        let center = if area > 0.0 {
            (left.area_weighted_centroid + right.area_weighted_centroid) / area
        } else {
            node.bounds.center().as_dvec3()
        };
        let mut combined = left.shifted(left_center - center, &plan);
        combined.add(&right.shifted(right_center - center, &plan));
        moments[index] = (center, combined);
    }
    moments
        .par_iter()
        .enumerate()
        .map(|(index, (center, node_moments))| {
            let node = &nodes[index];
            let radius_sq = bvh.triangles[range(index)]
                .iter()
                .flatten()
                .map(|v| v.as_dvec3().distance_squared(*center))
                .fold(0.0f64, f64::max);
            let mut winding_node = acceptance(*center, radius_sq.sqrt(), beta);
            if node.is_leaf() {
                winding_node.link = node.first;
                winding_node.leaf_count = node.count;
            } else {
                winding_node.link = node.left;
            }
            (winding_node, node_moments.coefficients().narrowed())
        })
        .unzip()
}

/// A node's acceptance test for expansion centre `center`, radius `radius` and parameter `beta`.
fn acceptance(center: DVec3, radius: f64, beta: f32) -> WindingNode {
    let radius = radius as f32;
    let reach = beta * radius;
    WindingNode {
        center: center.as_vec3(),
        // A zero-radius node is all corners at its centre; β·0 would be NaN for β = ∞.
        far_distance_sq: if radius > 0.0 { reach * reach } else { 0.0 },
        link: 0,
        leaf_count: 0,
    }
}

/// A floating-point type the expansion can be evaluated in: `f32` for queries, `f64` for tests
/// that check the series term by term without single-precision noise.
pub(super) trait Real:
    Copy + Default + Add<Output = Self> + Mul<Output = Self> + AddAssign
{
    /// Square root.
    fn sqrt(self) -> Self;
    /// `1/self`.
    fn recip(self) -> Self;
}

impl Real for f32 {
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn recip(self) -> Self {
        f32::recip(self)
    }
}

impl Real for f64 {
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn recip(self) -> Self {
        f64::recip(self)
    }
}

/// The series as one homogeneous polynomial per order: `Ω ≈ Σ_{d=1..5} H_d(r) / |r|^(2d+1)`, with
/// `H_d` of degree `d` stored as coefficients over the sorted index tuples of degree `d`
/// (lexicographic, like the tables above). `H₁ = N·r`; the others collect the contractions of
/// `S`, `M`, `Q` and `R` with the derivatives of `1/|r|` (see [`Moments::coefficients`]), their
/// lower-degree parts multiplied by powers of `|r|²` to make each order homogeneous.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Coefficients<T> {
    /// `H₁`: the dipole, `N = ∫ n dA`.
    order1: [T; 3],
    /// `H₂`.
    order2: [T; 6],
    /// `H₃`.
    order3: [T; 10],
    /// `H₄`.
    order4: [T; 15],
    /// `H₅`.
    order5: [T; 21],
}

/// The coefficients the queries use.
pub(super) type Expansion = Coefficients<f32>;

impl Expansion {
    /// The expansion's solid angle (4π × winding number) at the query `q` with `r = centre − q`.
    #[inline]
    pub fn solid_angle(&self, r: Vec3) -> f32 {
        self.evaluate(r.to_array())
    }
}

impl Coefficients<f64> {
    /// Centre, radius (to the farthest corner) and coefficients of the expansion of `triangles`
    /// computed directly from them, in double precision: the reference the tests hold the
    /// hierarchical build and the series itself against.
    #[cfg(test)]
    pub fn of(triangles: &[[Vec3; 3]]) -> (DVec3, f64, Self) {
        let (center, moments) = Moments::of_triangles(triangles);
        let radius_sq = triangles
            .iter()
            .flatten()
            .map(|v| v.as_dvec3().distance_squared(center))
            .fold(0.0f64, f64::max);
        (center, radius_sq.sqrt(), moments.coefficients())
    }

    /// Single-precision copy.
    pub fn narrowed(&self) -> Expansion {
        let narrow = |x: &f64| *x as f32;
        Coefficients {
            order1: self.order1.each_ref().map(narrow),
            order2: self.order2.each_ref().map(narrow),
            order3: self.order3.each_ref().map(narrow),
            order4: self.order4.each_ref().map(narrow),
            order5: self.order5.each_ref().map(narrow),
        }
    }
}

/// `Σ a_i b_i` over four interleaved partial sums, so the additions do not form one long chain
/// of dependent operations (they did, and latency, not arithmetic, bounded the evaluation).
#[inline(always)]
fn dot<T: Real, const N: usize>(a: &[T; N], b: &[T; N]) -> T {
    let mut partial = [T::default(); 4];
    for i in 0..N {
        partial[i % 4] += a[i] * b[i];
    }
    (partial[0] + partial[1]) + (partial[2] + partial[3])
}

impl<T: Real> Coefficients<T> {
    /// The expansion's solid angle (4π × winding number) at offset `r = centre − q`.
    #[inline]
    pub fn evaluate(&self, r: [T; 3]) -> T {
        let [x, y, z] = r;
        let inv2 = (x * x + y * y + z * z).recip();
        let inv3 = inv2.sqrt() * inv2;
        // Monomials in the tables' order: each degree is x times all of the degree below, then y
        // times those without x, then z times the pure z power.
        let quadratic = [x * x, x * y, x * z, y * y, y * z, z * z];
        let mut cubic = [T::default(); 10];
        for slot in 0..6 {
            cubic[slot] = x * quadratic[slot];
        }
        for slot in 0..3 {
            cubic[6 + slot] = y * quadratic[3 + slot];
        }
        cubic[9] = z * quadratic[5];
        let mut quartic = [T::default(); 15];
        for slot in 0..10 {
            quartic[slot] = x * cubic[slot];
        }
        for slot in 0..4 {
            quartic[10 + slot] = y * cubic[6 + slot];
        }
        quartic[14] = z * cubic[9];
        let mut quintic = [T::default(); 21];
        for slot in 0..15 {
            quintic[slot] = x * quartic[slot];
        }
        for slot in 0..5 {
            quintic[15 + slot] = y * quartic[10 + slot];
        }
        quintic[20] = z * quartic[14];

        // Horner in 1/|r|²: H₁/|r|³ + H₂/|r|⁵ + … + H₅/|r|¹¹.
        let mut sum = dot(&self.order5, &quintic);
        sum = sum * inv2 + dot(&self.order4, &quartic);
        sum = sum * inv2 + dot(&self.order3, &cubic);
        sum = sum * inv2 + dot(&self.order2, &quadratic);
        sum = sum * inv2 + dot(&self.order1, &r);
        sum * inv3
    }
}
