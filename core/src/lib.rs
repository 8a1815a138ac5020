//! Shared types of voxcap and simcams: camera geometry and calibration
//! importers, configuration, rigs, the skeleton, the session format.
//!
//! Both the daemon (`voxcap`) and the simulated room (`simcams`) depend on
//! this crate; it depends on neither, which keeps the package graph acyclic.

pub mod config;
pub mod diag;
pub mod geometry;
pub mod rig;
pub mod rng;
pub mod session;
pub mod skeleton;
pub mod triggerbox;
