//! Training data: procedural shape classes (our ShapeNet), fractures and labelled sample sets.

pub mod balanced;
pub mod dataset;
pub mod fracture;
pub mod mesh_files;
pub mod samples;
pub mod shapes;
