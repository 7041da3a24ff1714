//! The rasteriser behind [`super::render_image`]: orthographic projection, edge functions over
//! pixel centres, a z-buffer and flat Lambert shading.

use glam::{Vec2, Vec3};

use super::{FRAME_MARGIN, RgbImage, View};
use shapemend::geometry::{Aabb, Mesh};

/// Colour of pixels no surface covers.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];

/// Share of the light that reaches every surface whatever its orientation, so faces turned away
/// from the light still show their colour.
const AMBIENT: f32 = 0.3;

/// An orthographic camera fitted to a box: maps a point of the meshes' frame to a pixel position
/// (x right, y down, in pixels from the cell's top-left corner) and a depth (larger is nearer).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Picture right, unit length.
    pub right: Vec3,
    /// Picture up, unit length, perpendicular to `right` and `toward_camera`.
    pub up: Vec3,
    /// From the object towards the camera, unit length.
    pub toward_camera: Vec3,
    /// The point that lands on the cell's centre.
    pub centre: Vec3,
    /// Pixels per unit length of the meshes' frame.
    pub pixels_per_unit: f32,
    /// Cell width in pixels.
    pub width: u32,
    /// Cell height in pixels.
    pub height: u32,
    /// Unit direction towards the light, in the meshes' frame.
    pub light: Vec3,
}

impl Camera {
    /// The camera of `view` that shows all of `bounds` in a `width`×`height` cell, centred, with
    /// [`FRAME_MARGIN`] of the smaller side free around it. `None` for an unusable view (a zero or
    /// non-finite direction, or `up` parallel to it) or an empty box.
    pub fn framing(view: &View, bounds: &Aabb, width: u32, height: u32) -> Option<Camera> {
        let toward_camera = view.toward_camera.try_normalize()?;
        let right = view.up.cross(toward_camera).try_normalize()?;
        let up = toward_camera.cross(right);
        if bounds.is_empty() || width == 0 || height == 0 {
            return None;
        }
        let corners = (0..8).map(|c| {
            Vec3::new(
                if c & 1 == 0 {
                    bounds.min.x
                } else {
                    bounds.max.x
                },
                if c & 2 == 0 {
                    bounds.min.y
                } else {
                    bounds.max.y
                },
                if c & 4 == 0 {
                    bounds.min.z
                } else {
                    bounds.max.z
                },
            )
        });
        let (mut low, mut high) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
        for corner in corners {
            let projected = Vec2::new(corner.dot(right), corner.dot(up));
            low = low.min(projected);
            high = high.max(projected);
        }
        let middle = 0.5 * (low + high);
        let extent = (high - low).max(Vec2::splat(1e-12 * (1.0 + bounds.diagonal())));
        let margin = 2.0 * FRAME_MARGIN * width.min(height) as f32;
        let pixels_per_unit =
            ((width as f32 - margin) / extent.x).min((height as f32 - margin) / extent.y);
        // Depth about the box centre keeps depths small, so f32 resolves nearby surfaces.
        let depth_origin = bounds.center().dot(toward_camera);
        let centre = middle.x * right + middle.y * up + depth_origin * toward_camera;
        // Over the viewer's left shoulder, so the top and the left faces are the bright ones.
        let light = (-0.35 * right + 0.55 * up + 0.75 * toward_camera).normalize();
        Some(Camera {
            right,
            up,
            toward_camera,
            centre,
            pixels_per_unit,
            width,
            height,
            light,
        })
    }

    /// Pixel position (x right, y down) and depth of `p`.
    pub fn project(&self, p: Vec3) -> (Vec2, f32) {
        let d = p - self.centre;
        let x = 0.5 * self.width as f32 + d.dot(self.right) * self.pixels_per_unit;
        let y = 0.5 * self.height as f32 - d.dot(self.up) * self.pixels_per_unit;
        (Vec2::new(x, y), d.dot(self.toward_camera))
    }

    /// The shaded colour of a face with unit normal `normal` and base colour `colour`. Faces are
    /// lit from whichever side faces the camera, so a mesh with flipped or inconsistent
    /// orientation still looks solid.
    fn shade(&self, normal: Vec3, colour: [u8; 3]) -> [u8; 3] {
        let facing = if normal.dot(self.toward_camera) < 0.0 {
            -normal
        } else {
            normal
        };
        let intensity = AMBIENT + (1.0 - AMBIENT) * facing.dot(self.light).max(0.0);
        colour.map(|c| (f32::from(c) * intensity).round().clamp(0.0, 255.0) as u8)
    }
}

/// Draws every triangle of `parts` into a fresh cell image of the camera's size.
pub(super) fn draw(parts: &[(Mesh, [u8; 3])], camera: &Camera) -> RgbImage {
    let (width, height) = (camera.width as usize, camera.height as usize);
    let mut image = RgbImage::filled(camera.width, camera.height, BACKGROUND);
    let mut depth = vec![f32::NEG_INFINITY; width * height];
    for (mesh, colour) in parts {
        for corners in mesh.corners() {
            let normal = (corners[1] - corners[0])
                .cross(corners[2] - corners[0])
                .normalize_or_zero();
            if normal == Vec3::ZERO {
                continue;
            }
            let shaded = camera.shade(normal, *colour);
            let projected = corners.map(|p| camera.project(p));
            fill_triangle(&projected, width, height, |pixel, z| {
                if z > depth[pixel] {
                    depth[pixel] = z;
                    image.pixels[3 * pixel..3 * pixel + 3].copy_from_slice(&shaded);
                }
            });
        }
    }
    image
}

/// Calls `plot(pixel index, depth)` for every pixel whose centre lies inside the projected
/// triangle (edges included, so triangles sharing an edge leave no gap between them).
fn fill_triangle(
    corners: &[(Vec2, f32); 3],
    width: usize,
    height: usize,
    mut plot: impl FnMut(usize, f32),
) {
    let [(a, za), (b, zb), (c, zc)] = *corners;
    let area = edge(a, b, c);
    // Seen edge-on, a triangle covers no pixel centre.
    if area.abs() <= f32::EPSILON * (a.abs().max(b.abs()).max(c.abs())).max_element() {
        return;
    }
    let low = a.min(b).min(c);
    let high = a.max(b).max(c);
    let x_start = (low.x - 0.5).ceil().max(0.0) as usize;
    let y_start = (low.y - 0.5).ceil().max(0.0) as usize;
    let x_end = ((high.x - 0.5).floor() + 1.0).clamp(0.0, width as f32) as usize;
    let y_end = ((high.y - 0.5).floor() + 1.0).clamp(0.0, height as f32) as usize;
    let inverse_area = 1.0 / area;
    for y in y_start..y_end {
        for x in x_start..x_end {
            let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            // Barycentric weights; all share the sign of the area inside the triangle.
            let wa = edge(b, c, p) * inverse_area;
            let wb = edge(c, a, p) * inverse_area;
            let wc = edge(a, b, p) * inverse_area;
            if wa >= 0.0 && wb >= 0.0 && wc >= 0.0 {
                plot(y * width + x, wa * za + wb * zb + wc * zc);
            }
        }
    }
}

/// Twice the signed area of the triangle (a, b, p).
fn edge(a: Vec2, b: Vec2, p: Vec2) -> f32 {
    (b - a).perp_dot(p - a)
}
