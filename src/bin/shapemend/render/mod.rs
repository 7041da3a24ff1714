//! Pictures of meshes without a 3-D viewer: a small software rasteriser and a PNG writer.
//!
//! [`render_png`] draws coloured parts (typically the fractured part grey and the restoration
//! coloured) from a few orthographic directions, one view per cell of a grid, each view framed
//! on the bounding box of all parts together so the parts keep their relative placement. Shading
//! is flat Lambert from a light over the viewer's shoulder plus an ambient term; hidden surfaces
//! are resolved with a z-buffer. Every view is drawn sequentially in triangle order, so the image
//! is bit-for-bit the same on every run and for any thread count (views are drawn in parallel,
//! each into its own buffer).

mod raster;

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use rayon::prelude::*;
use thiserror::Error;

use shapemend::geometry::mesh::MeshError;
use shapemend::geometry::{Aabb, Mesh, UpAxis};

pub use raster::{BACKGROUND, Camera};

/// Colour of the fractured part in restoration pictures.
pub const FRACTURED_GREY: [u8; 3] = [176, 176, 176];

/// Colour of the predicted restoration in restoration pictures.
pub const RESTORATION_COLOUR: [u8; 3] = [232, 112, 40];

/// Share of a cell's smaller side left empty around the framed object, on each side.
pub const FRAME_MARGIN: f32 = 0.05;

/// Why a picture could not be made.
#[derive(Debug, Error)]
pub enum RenderError {
    /// No view was asked for.
    #[error("at least one view is needed")]
    NoViews,
    /// The image is too small to give every view a cell of at least 8×8 pixels, or too large.
    #[error("an image of {width}×{height} pixels cannot hold {views} views of at least 8×8")]
    BadSize {
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// Views requested.
        views: usize,
    },
    /// A part's arrays are not a valid mesh.
    #[error("part {index}: {source}")]
    InvalidMesh {
        /// Position of the part in the list.
        index: usize,
        /// What is wrong with it.
        source: MeshError,
    },
    /// Every part is empty: there is nothing to frame.
    #[error("nothing to draw: every part is empty")]
    NothingToDraw,
    /// A view's direction or up vector is unusable (zero, not finite, or parallel).
    #[error("view {index} has an unusable direction or up vector")]
    BadView {
        /// Position of the view in the list.
        index: usize,
    },
    /// Creating or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: PNG encoding failed: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
}

/// An 8-bit RGB image, rows top to bottom, three bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width · height · 3` bytes.
    pub pixels: Vec<u8>,
}

impl RgbImage {
    /// An image of one colour.
    pub fn filled(width: u32, height: u32, colour: [u8; 3]) -> Self {
        let count = width as usize * height as usize;
        Self {
            width,
            height,
            pixels: colour.repeat(count),
        }
    }

    /// The colour at column `x`, row `y` (`None` outside the image).
    #[cfg(test)]
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = 3 * (y as usize * self.width as usize + x as usize);
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }

    /// Every pixel's colour, row by row.
    #[cfg(test)]
    pub fn colours(&self) -> impl Iterator<Item = [u8; 3]> + '_ {
        self.pixels.chunks_exact(3).map(|c| [c[0], c[1], c[2]])
    }

    /// Copies `other` into this image with its top-left corner at (`x`, `y`), clipped.
    fn blit(&mut self, other: &RgbImage, x: u32, y: u32) {
        let rows = other.height.min(self.height.saturating_sub(y)) as usize;
        let cols = other.width.min(self.width.saturating_sub(x)) as usize;
        for row in 0..rows {
            let from = 3 * row * other.width as usize;
            let to = 3 * ((y as usize + row) * self.width as usize + x as usize);
            self.pixels[to..to + 3 * cols].copy_from_slice(&other.pixels[from..from + 3 * cols]);
        }
    }

    /// Writes the image as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let io = |source| RenderError::Io {
            path: path.to_path_buf(),
            source,
        };
        let encoding = |source| RenderError::Png {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let mut encoder = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(encoding)?;
        writer.write_image_data(&self.pixels).map_err(encoding)?;
        writer.finish().map_err(encoding)
    }
}

/// An orthographic view: the camera sits far away along `toward_camera` from the object and
/// looks back at it, with `up` pointing up in the picture. Both are in the meshes' frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// From the object towards the camera.
    pub toward_camera: Vec3,
    /// The direction that appears upwards in the picture (made perpendicular to the viewing
    /// direction when the picture is drawn).
    pub up: Vec3,
}

impl View {
    /// Seen from the front (+Z of a Y-up frame), `up` up.
    pub fn front(up: UpAxis) -> Self {
        Self::from_y_up(up, Vec3::Z, Vec3::Y)
    }

    /// Seen from the right side (+X of a Y-up frame).
    pub fn side(up: UpAxis) -> Self {
        Self::from_y_up(up, Vec3::X, Vec3::Y)
    }

    /// Seen from above, the front at the bottom of the picture.
    pub fn top(up: UpAxis) -> Self {
        Self::from_y_up(up, Vec3::Y, -Vec3::Z)
    }

    /// Seen from the front right and a little above, the usual three-quarter view.
    pub fn three_quarter(up: UpAxis) -> Self {
        Self::from_y_up(up, Vec3::new(1.0, 0.8, 1.2), Vec3::Y)
    }

    /// Front, side, top and three-quarter views, for a 2×2 grid.
    pub fn standard(up: UpAxis) -> [View; 4] {
        [
            Self::front(up),
            Self::side(up),
            Self::top(up),
            Self::three_quarter(up),
        ]
    }

    /// A view given in the Y-up model frame, turned into a frame whose up axis is `up`.
    fn from_y_up(up: UpAxis, toward_camera: Vec3, picture_up: Vec3) -> Self {
        // rotation_to_y_up maps the caller's frame to Y-up; its transpose maps back.
        let to_caller: Mat3 = up.rotation_to_y_up().transpose();
        Self {
            toward_camera: to_caller * toward_camera.normalize(),
            up: to_caller * picture_up,
        }
    }
}

/// Columns and rows of the grid that holds `views` pictures: as square as possible, wider than
/// tall (1 → 1×1, 2 → 2×1, 3 and 4 → 2×2, 5 and 6 → 3×2).
pub fn grid_shape(views: usize) -> (u32, u32) {
    let columns = (views as f64).sqrt().ceil().max(1.0) as usize;
    let rows = views.div_ceil(columns).max(1);
    (columns as u32, rows as u32)
}

/// Draws `parts` (each a mesh and its colour) from every view into one `width`×`height` image,
/// the views laid out row by row in a [`grid_shape`] grid of equal cells, each framed on the
/// union of the parts' bounding boxes. Empty parts are skipped; at least one must have triangles.
pub fn render_image(
    parts: &[(Mesh, [u8; 3])],
    views: &[View],
    width: u32,
    height: u32,
) -> Result<RgbImage, RenderError> {
    if views.is_empty() {
        return Err(RenderError::NoViews);
    }
    let (columns, rows) = grid_shape(views.len());
    let (cell_width, cell_height) = (width / columns, height / rows);
    // The byte count must fit comfortably in memory: 2¹⁴ pixels a side is far beyond any use.
    const MAX_SIDE: u32 = 1 << 14;
    if cell_width < 8 || cell_height < 8 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(RenderError::BadSize {
            width,
            height,
            views: views.len(),
        });
    }
    let mut bounds = Aabb::EMPTY;
    for (index, (mesh, _)) in parts.iter().enumerate() {
        mesh.validate()
            .map_err(|source| RenderError::InvalidMesh { index, source })?;
        if !mesh.is_empty() {
            bounds = bounds.union(mesh.bbox());
        }
    }
    if bounds.is_empty() {
        return Err(RenderError::NothingToDraw);
    }
    let cameras = views
        .iter()
        .enumerate()
        .map(|(index, view)| {
            Camera::framing(view, &bounds, cell_width, cell_height)
                .ok_or(RenderError::BadView { index })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let cells: Vec<RgbImage> = cameras
        .par_iter()
        .map(|camera| raster::draw(parts, camera))
        .collect();
    let mut image = RgbImage::filled(width, height, BACKGROUND);
    for (i, cell) in cells.iter().enumerate() {
        let (column, row) = (i as u32 % columns, i as u32 / columns);
        image.blit(cell, column * cell_width, row * cell_height);
    }
    Ok(image)
}

/// [`render_image`], written to `path` as a PNG.
pub fn render_png(
    parts: &[(Mesh, [u8; 3])],
    views: &[View],
    width: u32,
    height: u32,
    path: &Path,
) -> Result<(), RenderError> {
    render_image(parts, views, width, height)?.write_png(path)
}

/// The usual restoration picture: the fractured part grey, the restoration orange, from the four
/// [`View::standard`] directions of a frame whose up axis is `up`, written to `path`.
pub fn render_restoration_png(
    fractured: &Mesh,
    restoration: &Mesh,
    up: UpAxis,
    width: u32,
    height: u32,
    path: &Path,
) -> Result<(), RenderError> {
    let parts = [
        (fractured.clone(), FRACTURED_GREY),
        (restoration.clone(), RESTORATION_COLOUR),
    ];
    render_png(&parts, &View::standard(up), width, height, path)
}

#[cfg(test)]
mod tests;
