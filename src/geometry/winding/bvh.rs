//! A bounding volume hierarchy over triangles, built with binned SAH into a flat node array.

use glam::Vec3;

use crate::geometry::mesh::Aabb;

/// Leaves never hold more triangles than this: larger ranges are always split, by SAH where a
/// plane separates their centroids and at the object median otherwise.
pub(super) const MAX_LEAF_TRIANGLES: usize = 8;

/// Ranges this small become leaves without evaluating splits.
const MIN_SPLIT_TRIANGLES: usize = 4;

/// SAH bins per axis.
const BINS: usize = 16;

/// Cost of visiting a node, in units of one triangle test.
const TRAVERSAL_COST: f32 = 1.0;

/// Below this depth splits follow SAH; deeper ranges are split at the object median, which
/// halves them, so no path is longer than `SAH_DEPTH_LIMIT + 32` and query stacks stay bounded.
const SAH_DEPTH_LIMIT: usize = 64;

/// Capacity of the fixed traversal stacks: the deepest path plus one sibling per level.
pub(super) const STACK_CAPACITY: usize = SAH_DEPTH_LIMIT + 34;

/// Node of the flat hierarchy. Every node covers the contiguous triangle range
/// `first..first + count` of the reordered triangle array, and children always come after their
/// parent in the node array (the moments are accumulated bottom-up by walking it backwards).
#[derive(Debug, Clone, Copy)]
pub(super) struct Node {
    /// Box around the node's triangles.
    pub bounds: Aabb,
    /// First triangle of the range.
    pub first: u32,
    /// Number of triangles in the range.
    pub count: u32,
    /// Index of the left child (the right one follows it); [`Node::LEAF`] for leaves.
    pub left: u32,
}

impl Node {
    /// Marker in [`Node::left`] for leaves.
    pub const LEAF: u32 = u32::MAX;

    /// True for leaves.
    pub fn is_leaf(&self) -> bool {
        self.left == Self::LEAF
    }
}

/// The hierarchy and the triangles in leaf order.
#[derive(Debug, Clone)]
pub(super) struct Bvh {
    /// Nodes, root first; empty for a mesh without triangles.
    pub nodes: Vec<Node>,
    /// Triangle corners, reordered so each node's triangles are contiguous.
    pub triangles: Vec<[Vec3; 3]>,
}

/// One triangle's box and centroid, what the builder partitions.
#[derive(Clone, Copy)]
struct BuildItem {
    bounds: Aabb,
    centroid: Vec3,
    index: u32,
}

/// Accumulated box and count of one SAH bin (or one side of a candidate split).
#[derive(Clone, Copy)]
struct Bin {
    bounds: Aabb,
    count: usize,
}

impl Bin {
    const EMPTY: Bin = Bin {
        bounds: Aabb::EMPTY,
        count: 0,
    };

    fn add(&mut self, other: &Bin) {
        self.bounds = self.bounds.union(other.bounds);
        self.count += other.count;
    }
}

/// Half the surface area of a box, the SAH's probability measure up to a constant factor.
fn half_area(b: &Aabb) -> f32 {
    if b.is_empty() {
        return 0.0;
    }
    let e = b.extent();
    e.x * e.y + e.y * e.z + e.z * e.x
}

impl Bvh {
    /// Builds the hierarchy over `triangles` (corner triples in any order).
    pub fn build(triangles: Vec<[Vec3; 3]>) -> Self {
        if triangles.is_empty() {
            return Self {
                nodes: Vec::new(),
                triangles,
            };
        }
        let mut items: Vec<BuildItem> = triangles
            .iter()
            .enumerate()
            .map(|(index, corners)| {
                let bounds = Aabb::from_points(corners.iter().copied());
                BuildItem {
                    bounds,
                    centroid: (corners[0] + corners[1] + corners[2]) / 3.0,
                    index: index as u32,
                }
            })
            .collect();

        let mut nodes = Vec::new();
        nodes.push(Node {
            bounds: Aabb::EMPTY,
            first: 0,
            count: items.len() as u32,
            left: Node::LEAF,
        });
        // (node index, depth) of nodes whose range is set but which are not yet split.
        let mut pending = vec![(0usize, 0usize)];
        while let Some((node_index, depth)) = pending.pop() {
            let first = nodes[node_index].first as usize;
            let count = nodes[node_index].count as usize;
            let range = &mut items[first..first + count];
            let bounds = range
                .iter()
                .fold(Aabb::EMPTY, |b, item| b.union(item.bounds));
            nodes[node_index].bounds = bounds;
            if count <= MIN_SPLIT_TRIANGLES {
                continue;
            }
            let Some(left_count) = choose_split(range, &bounds, depth) else {
                continue;
            };
            let left = nodes.len();
            nodes[node_index].left = left as u32;
            for (child_first, child_count) in [
                (first, left_count),
                (first + left_count, count - left_count),
            ] {
                nodes.push(Node {
                    bounds: Aabb::EMPTY,
                    first: child_first as u32,
                    count: child_count as u32,
                    left: Node::LEAF,
                });
            }
            pending.push((left + 1, depth + 1));
            pending.push((left, depth + 1));
        }

        let ordered = items
            .iter()
            .map(|item| triangles[item.index as usize])
            .collect();
        Self {
            nodes,
            triangles: ordered,
        }
    }
}

/// Partitions `range` for a split and returns the size of its left part, or `None` when the
/// range should stay a leaf.
fn choose_split(range: &mut [BuildItem], bounds: &Aabb, depth: usize) -> Option<usize> {
    let count = range.len();
    let centroid_bounds = Aabb::from_points(range.iter().map(|item| item.centroid));
    let extent = centroid_bounds.extent();
    let axis = extent.max_position();
    let object_median = |range: &mut [BuildItem]| {
        // Sorting by (centroid, original index) keeps the build independent of the input's
        // incidental order among equal keys.
        range.sort_unstable_by(|a, b| {
            a.centroid[axis]
                .total_cmp(&b.centroid[axis])
                .then(a.index.cmp(&b.index))
        });
        Some(count / 2)
    };
    if extent[axis] <= 0.0 {
        // All centroids coincide: no plane separates them, so split by index to bound leaf size.
        return if count > MAX_LEAF_TRIANGLES {
            object_median(range)
        } else {
            None
        };
    }
    if depth >= SAH_DEPTH_LIMIT {
        return object_median(range);
    }

    let mut best: Option<(f32, usize, usize)> = None; // (cost, axis, bins left of the plane)
    for candidate_axis in 0..3 {
        let low = centroid_bounds.min[candidate_axis];
        let span = extent[candidate_axis];
        if span <= 0.0 {
            continue;
        }
        let scale = BINS as f32 / span;
        let bin_of = |c: f32| (((c - low) * scale) as usize).min(BINS - 1);
        let mut bins = [Bin::EMPTY; BINS];
        for item in range.iter() {
            let bin = &mut bins[bin_of(item.centroid[candidate_axis])];
            bin.bounds = bin.bounds.union(item.bounds);
            bin.count += 1;
        }
        // Right-to-left sweep gives every plane its right-hand cost; the left-to-right sweep
        // below pairs it with the left-hand one.
        let mut right_costs = [0.0f32; BINS];
        let mut right = Bin::EMPTY;
        for plane in (1..BINS).rev() {
            right.add(&bins[plane]);
            right_costs[plane] = half_area(&right.bounds) * right.count as f32;
        }
        let mut left = Bin::EMPTY;
        for plane in 1..BINS {
            left.add(&bins[plane - 1]);
            if left.count == 0 || left.count == count {
                continue;
            }
            let cost = half_area(&left.bounds) * left.count as f32 + right_costs[plane];
            if best.is_none_or(|(best_cost, _, _)| cost < best_cost) {
                best = Some((cost, candidate_axis, plane));
            }
        }
    }

    let parent_area = half_area(bounds);
    let leaf_cost = count as f32;
    let Some((cost, split_axis, plane)) = best else {
        return if count > MAX_LEAF_TRIANGLES {
            object_median(range)
        } else {
            None
        };
    };
    let split_cost = if parent_area > 0.0 {
        TRAVERSAL_COST + cost / parent_area
    } else {
        // A flat-zero box (all triangles on one point) has no area to weigh: split by count.
        TRAVERSAL_COST + count as f32 * 0.5
    };
    if count <= MAX_LEAF_TRIANGLES && split_cost >= leaf_cost {
        return None;
    }
    let low = centroid_bounds.min[split_axis];
    let scale = BINS as f32 / extent[split_axis];
    let goes_left = |item: &BuildItem| {
        ((((item.centroid[split_axis] - low) * scale) as usize).min(BINS - 1)) < plane
    };
    let left_count = partition(range, goes_left);
    if left_count == 0 || left_count == count {
        return object_median(range);
    }
    Some(left_count)
}

/// Stable two-way partition: items satisfying `goes_left` first, each side in its former order.
fn partition(range: &mut [BuildItem], goes_left: impl Fn(&BuildItem) -> bool) -> usize {
    let (left, right): (Vec<BuildItem>, Vec<BuildItem>) =
        range.iter().partition(|item| goes_left(item));
    let left_count = left.len();
    for (slot, item) in range.iter_mut().zip(left.into_iter().chain(right)) {
        *slot = item;
    }
    left_count
}
