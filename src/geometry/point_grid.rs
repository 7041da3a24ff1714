//! A hash grid of points for "is there a point within r of p" queries: what vertex welding and
//! the join's fracture-face rule both ask.

use std::collections::HashMap;

use glam::{IVec3, Vec3};

/// Points bucketed on a grid whose cell size is the query radius, so every point within the
/// radius of a query lies in the query's cell or one of its 26 neighbours.
#[derive(Debug, Clone)]
pub struct PointGrid<T> {
    radius: f32,
    inverse: f32,
    cells: HashMap<IVec3, Vec<(Vec3, T)>>,
}

impl<T: Copy> PointGrid<T> {
    /// An empty grid for queries of `radius` (finite and positive).
    pub fn new(radius: f32) -> Self {
        Self {
            radius,
            inverse: 1.0 / radius,
            cells: HashMap::new(),
        }
    }

    fn cell_of(&self, p: Vec3) -> IVec3 {
        (p * self.inverse).floor().as_ivec3()
    }

    /// Adds `p` with its `value`.
    pub fn insert(&mut self, p: Vec3, value: T) {
        let cell = self.cell_of(p);
        self.cells.entry(cell).or_default().push((p, value));
    }

    /// The value of the first point within the radius of `p` (cells searched z, y, x from −1
    /// to 1, points in insertion order), if any.
    pub fn find_within(&self, p: Vec3) -> Option<T> {
        let cell = self.cell_of(p);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let near = self.cells.get(&(cell + IVec3::new(dx, dy, dz)));
                    if let Some(&(_, value)) = near
                        .into_iter()
                        .flatten()
                        .find(|(q, _)| q.distance(p) <= self.radius)
                    {
                        return Some(value);
                    }
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_first_point_within_the_radius_across_cell_borders() {
        let mut grid = PointGrid::new(0.1);
        grid.insert(Vec3::new(0.099, 0.0, 0.0), 1);
        grid.insert(Vec3::new(0.101, 0.0, 0.0), 2);
        grid.insert(Vec3::new(1.0, 0.0, 0.0), 3);
        assert_eq!(grid.find_within(Vec3::new(0.15, 0.0, 0.0)), Some(1));
        assert_eq!(grid.find_within(Vec3::new(0.2, 0.0, 0.0)), Some(2));
        assert_eq!(grid.find_within(Vec3::new(0.5, 0.0, 0.0)), None);
    }
}
