//! A session's timeline: empty-room framesets, then a T-pose held for a
//! second and blended into the motion over half a second (as an actor starts
//! a take, and so a tracker can initialise), then the motion — placed on the
//! floor and inside the capture volume.

use super::Motion;
use super::builtin::{BodyPose, FOOT_BALL_Z_MM};
use glam::{DVec2, DVec3};
use voxcap_core::config::Volume;
use voxcap_core::skeleton::{BoneDirections, Joint, JointPositions};

/// Seconds of T-pose at the start.
pub const TPOSE_HOLD_S: f64 = 1.0;
/// Seconds of blending from the T-pose into the motion.
pub const TPOSE_BLEND_S: f64 = 0.5;
/// Clearance kept between any joint and the volume's sides, mm (a hand reaches ~170 mm past the wrist).
pub const SIDE_MARGIN_MM: f64 = 230.0;
/// Clearance above the head centre, mm.
pub const TOP_MARGIN_MM: f64 = 140.0;

/// How the motion was placed.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    /// Rotation about the vertical applied to the motion, degrees.
    pub rotation_deg: f64,
    /// Factor applied to the root's horizontal travel (1 = untouched; less
    /// when the motion travels further than the volume allows).
    pub travel_scale: f64,
    /// Vertical shift that put the feet on the floor, mm.
    pub ground_shift_mm: f64,
    /// Person frames that held the motion's last frame because it was too short.
    pub held_frames: usize,
}

/// Facing direction (radians from +X) of a pose, from its hips.
pub fn heading_of(p: &JointPositions) -> f64 {
    let left = p.get(Joint::LHip) - p.get(Joint::RHip);
    let fwd = DVec3::new(left.x, left.y, 0.0).cross(DVec3::Z);
    fwd.y.atan2(fwd.x)
}

fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// The person frames of a session: T-pose, blend, motion, `n` in all.
pub fn person_frames(
    motion: &Motion,
    volume: &Volume,
    n: usize,
) -> Result<(Vec<JointPositions>, Placement), String> {
    if motion.frames.is_empty() {
        return Err(format!("motion {} has no frames", motion.name));
    }
    let rate = motion.rate_hz;
    // 1. Feet on the floor: the 2nd percentile of the lower ball of foot at FOOT_BALL_Z.
    let mut lows: Vec<f64> = motion
        .frames
        .iter()
        .map(|p| p.get(Joint::LFoot).z.min(p.get(Joint::RFoot).z))
        .collect();
    lows.sort_by(f64::total_cmp);
    let low = lows[(lows.len() as f64 * 0.02) as usize];
    let ground = FOOT_BALL_Z_MM - low;
    let frames: Vec<JointPositions> = motion
        .frames
        .iter()
        .map(|p| p.translated(DVec3::new(0.0, 0.0, ground)))
        .collect();
    // 2. T-pose where the motion starts, facing its way.
    let first = frames[0];
    let r0 = first.get(Joint::Root);
    let t =
        BodyPose::tpose(DVec2::new(r0.x, r0.y), heading_of(&first)).to_positions(&motion.lengths);
    let hold = (TPOSE_HOLD_S * rate).round() as usize;
    let blend = (TPOSE_BLEND_S * rate).round() as usize;
    let td = BoneDirections::from_positions(&t);
    let fd = BoneDirections::from_positions(&first);
    let mut seq = Vec::with_capacity(n);
    let mut held = 0;
    for k in 0..n {
        let p = if k < hold {
            t
        } else if k < hold + blend {
            let w = smooth((k - hold + 1) as f64 / (blend + 1) as f64);
            td.blend(&fd, w).to_positions(&motion.lengths)
        } else {
            let m = k - hold - blend;
            if m >= frames.len() {
                held += 1;
            }
            frames[m.min(frames.len() - 1)]
        };
        seq.push(p);
    }
    // 3. Inside the volume: best rotation, then the largest travel scale that fits.
    let c = seq.iter().map(|p| p.get(Joint::Root)).sum::<DVec3>() / seq.len() as f64;
    let top = seq
        .iter()
        .map(|p| p.0.iter().map(|q| q.z).fold(f64::MIN, f64::max))
        .fold(f64::MIN, f64::max);
    if top + TOP_MARGIN_MM > volume.max_mm.z || volume.min_mm.z > 0.0 {
        return Err(format!(
            "the person reaches {:.0} mm (plus {TOP_MARGIN_MM} mm of head) but the volume spans z {:.0}..{:.0} mm",
            top, volume.min_mm.z, volume.max_mm.z
        ));
    }
    let room = [
        volume.max_mm.x - volume.min_mm.x - 2.0 * SIDE_MARGIN_MM,
        volume.max_mm.y - volume.min_mm.y - 2.0 * SIDE_MARGIN_MM,
    ];
    let place = |angle: f64, s: f64| -> Vec<JointPositions> {
        let (sn, cs) = angle.sin_cos();
        let rot = |v: DVec3| DVec3::new(cs * v.x - sn * v.y, sn * v.x + cs * v.y, v.z);
        seq.iter()
            .map(|p| {
                let root = p.get(Joint::Root);
                let root_new = c
                    + rot(DVec3::new(root.x - c.x, root.y - c.y, 0.0)) * s
                    + DVec3::new(0.0, 0.0, root.z - c.z);
                let mut out = JointPositions::default();
                for j in Joint::ALL {
                    out.set(j, root_new + rot(p.get(j) - root));
                }
                out
            })
            .collect()
    };
    let extent = |ps: &[JointPositions]| -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::MAX; 2];
        let mut hi = [f64::MIN; 2];
        for p in ps {
            for q in &p.0 {
                lo[0] = lo[0].min(q.x);
                lo[1] = lo[1].min(q.y);
                hi[0] = hi[0].max(q.x);
                hi[1] = hi[1].max(q.y);
            }
        }
        (lo, hi)
    };
    let fits = |ps: &[JointPositions]| {
        let (lo, hi) = extent(ps);
        hi[0] - lo[0] <= room[0] && hi[1] - lo[1] <= room[1]
    };
    let mut best: Option<(f64, f64)> = None;
    for step in 0..90 {
        let angle = (step as f64 * 2.0).to_radians();
        // Largest scale in 1%-steps that fits.
        let mut s = 1.0f64;
        while s >= 0.0 && !fits(&place(angle, s)) {
            s -= 0.01;
        }
        if s < 0.0 {
            continue;
        }
        if best.is_none_or(|(_, bs)| s > bs + 1e-9) {
            best = Some((angle, s));
        }
        if s >= 1.0 {
            break;
        }
    }
    let (angle, s) = best.ok_or_else(|| {
        format!(
            "the person does not fit in the {:.0}×{:.0} mm volume even standing still",
            volume.max_mm.x - volume.min_mm.x,
            volume.max_mm.y - volume.min_mm.y
        )
    })?;
    let mut placed = place(angle, s.min(1.0));
    let (lo, hi) = extent(&placed);
    let centre = volume.centre_mm();
    let shift = DVec3::new(
        centre.x - (lo[0] + hi[0]) / 2.0,
        centre.y - (lo[1] + hi[1]) / 2.0,
        0.0,
    );
    for p in &mut placed {
        *p = p.translated(shift);
    }
    Ok((
        placed,
        Placement {
            rotation_deg: angle.to_degrees(),
            travel_scale: s.min(1.0),
            ground_shift_mm: ground,
            held_frames: held,
        },
    ))
}
