//! The volume core of fastervoxelpose: multi-view heatmap back-projection for Faster VoxelPose.
//!
//! Plain Rust (no Python types): cameras and views ([`camera`], [`views`]), voxel spaces
//! ([`space`]), bilinear taps ([`sampling`]), the per-rig sampling table ([`table`]), the
//! table-driven kernels ([`backproject`]: volume, bird's-eye map, columns) and the on-the-fly
//! person planes ([`person`]); the refinement stage's kernels ([`triangulation`],
//! [`heatmap_peaks`], [`association`]). The pyo3 binding lives in `python.rs` behind the `python`
//! feature.

pub mod association;
pub mod backproject;
pub mod camera;
pub mod error;
pub mod heatmap_peaks;
pub mod heatmaps;
pub mod person;
pub mod pool;
pub mod sampling;
pub mod simd;
pub mod space;
pub mod table;
pub mod triangulation;
pub mod views;

#[cfg(test)]
mod testing;

#[cfg(feature = "python")]
mod python;
