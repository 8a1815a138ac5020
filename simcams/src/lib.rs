//! simcams: a simulated capture room for voxcap. It builds rigs, reads
//! humanoid BVH motion (or makes procedural motion), poses a synthetic person
//! and renders it through every camera like a real sensor, and writes voxcap
//! sessions with ground truth. It also stands in for the room's hardware: a
//! simulated Braid triggerbox on a pty and fake GigE Vision cameras.

#[cfg(feature = "gige")]
pub mod fakegige;
pub mod motion;
pub mod render;
pub mod rig;
pub mod session;
pub mod stamp;
pub mod triggerbox;
