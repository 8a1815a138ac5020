//! Trigger control: what fires the cameras and how pulses relate to host
//! time. `link` drives a Braid triggerbox over its serial link; `clock`
//! holds the least-squares clock model both it and the software pulser
//! publish; `pulser` is the software trigger (voxcap itself is the clock).

pub mod clock;
pub mod link;
