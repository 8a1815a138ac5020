//! voxcap: real-time markerless multi-camera motion capture.
//!
//! The method is Lei & Zheng's voxel-based geometric model fit: silhouettes
//! from N synchronised cameras are carved into a visual hull of 5 mm voxels,
//! and a body of 12 cylinders and a head sphere on an 18-joint skeleton is
//! fitted to the hull's surface voxels, root first, each joint searching the
//! range its GM(1,1) grey prediction gives. See `docs/architecture.md` for
//! how the stages fit together.

pub mod acquire;
pub mod body;
pub mod capture;
pub mod carve;
pub mod clock;
pub mod daemon;
pub mod evaluate;
pub mod export;
pub mod info;
pub mod metrics;
pub mod notify;
pub mod output;
pub mod pipeline;
pub mod pose;
pub mod reconstruct;
pub mod record;
pub mod replay;
pub mod silhouette;
pub mod sync;
pub mod track;
pub mod trigger;

pub use voxcap_core as core;
