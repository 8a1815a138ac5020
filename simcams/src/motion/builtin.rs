//! Built-in procedural motions, needing no file: `tpose` (standing in a
//! T-pose, swaying), `arms` (fast arm raises, curls, circles, waves, knee
//! raises and punches), `walk` (walking a circle), `jacks` (jumping jacks).
//! They pose the default skeleton (a 1.74 m adult) through anatomical angles.

use super::Motion;
use glam::{DQuat, DVec2, DVec3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use voxcap_core::skeleton::{BoneDirections, BoneLengths, JOINT_COUNT, Joint, JointPositions};

pub const NAMES: [&str; 4] = ["tpose", "arms", "walk", "jacks"];

/// Height of the ball of the foot above the floor when standing, mm.
pub const FOOT_BALL_Z_MM: f64 = 30.0;

/// Bone lengths of the default skeleton, mm.
pub fn default_lengths() -> BoneLengths {
    let mut l = [0.0; JOINT_COUNT];
    let mut set = |j: Joint, v: f64| l[j.index()] = v;
    set(Joint::Breast, 480.0);
    set(Joint::Neck, 120.0);
    set(Joint::Head, 80.0);
    for (s, e, h) in [
        (Joint::LShoulder, Joint::LElbow, Joint::LHand),
        (Joint::RShoulder, Joint::RElbow, Joint::RHand),
    ] {
        set(s, 180.0);
        set(e, 290.0);
        set(h, 250.0);
    }
    for (h, k, a, f) in [
        (Joint::LHip, Joint::LKnee, Joint::LAnkle, Joint::LFoot),
        (Joint::RHip, Joint::RKnee, Joint::RAnkle, Joint::RFoot),
    ] {
        set(h, 90.0);
        set(k, 420.0);
        set(a, 410.0);
        set(f, 140.0);
    }
    BoneLengths(l)
}

/// One arm: `raise` is the angle from hanging down, `azimuth` turns the
/// plane of the raise from sideways (0) to forward (π/2), `flex` bends the elbow.
#[derive(Clone, Copy, Debug, Default)]
pub struct ArmPose {
    pub raise: f64,
    pub azimuth: f64,
    pub flex: f64,
}

/// One leg: hip flexion (forward swing), abduction (sideways), knee flexion,
/// ankle plantarflexion; radians.
#[derive(Clone, Copy, Debug, Default)]
pub struct LegPose {
    pub hip_flex: f64,
    pub abduct: f64,
    pub knee: f64,
    pub plantar: f64,
}

/// A whole-body pose in anatomical terms.
#[derive(Clone, Copy, Debug, Default)]
pub struct BodyPose {
    pub root_xy: DVec2,
    /// Facing direction, radians from +X.
    pub heading: f64,
    /// Forward lean of the torso, radians.
    pub lean: f64,
    /// Torso twist relative to the pelvis, radians.
    pub twist: f64,
    /// Head nod (forward), radians.
    pub nod: f64,
    pub arms: [ArmPose; 2],
    pub legs: [LegPose; 2],
    /// Height added after ground contact (jumps), mm.
    pub lift_mm: f64,
}

fn rotate(v: DVec3, axis: DVec3, angle: f64) -> DVec3 {
    match axis.try_normalize() {
        Some(k) => DQuat::from_axis_angle(k, angle) * v,
        None => v,
    }
}

/// Foot drop angle: the ball lies below the ankle by this angle when flat.
fn foot_drop(lengths: &BoneLengths) -> f64 {
    let ankle_z = 85.0;
    let l = lengths.get(Joint::LFoot).max(1.0);
    ((ankle_z - FOOT_BALL_Z_MM) / l).clamp(-1.0, 1.0).asin()
}

impl BodyPose {
    /// The T-pose facing `heading`.
    pub fn tpose(root_xy: DVec2, heading: f64) -> Self {
        let arm = ArmPose {
            raise: FRAC_PI_2,
            azimuth: 0.0,
            flex: 0.0,
        };
        let leg = LegPose {
            abduct: 0.03,
            ..Default::default()
        };
        BodyPose {
            root_xy,
            heading,
            arms: [arm, arm],
            legs: [leg, leg],
            ..Default::default()
        }
    }

    /// Bone directions, and the root placed so the lowest foot touches the floor.
    pub fn to_positions(&self, lengths: &BoneLengths) -> JointPositions {
        let u = DVec3::Z;
        let f = DVec3::new(self.heading.cos(), self.heading.sin(), 0.0);
        let l = u.cross(f);
        let mut dirs = [DVec3::Z; JOINT_COUNT];
        let set =
            |dirs: &mut [DVec3; JOINT_COUNT], j: Joint, d: DVec3| dirs[j.index()] = d.normalize();
        // Pelvis.
        set(&mut dirs, Joint::LHip, l);
        set(&mut dirs, Joint::RHip, -l);
        // Torso: lean forward, twist about the spine.
        let spine = rotate(u, l, self.lean); // rotating u about l tilts it toward f
        let tf = rotate(f, u, self.twist);
        let tl = u.cross(tf);
        set(&mut dirs, Joint::Breast, spine);
        set(&mut dirs, Joint::Neck, spine);
        let head_dir = rotate(spine + tf * 0.35, tl, self.nod);
        set(&mut dirs, Joint::Head, head_dir);
        set(&mut dirs, Joint::LShoulder, tl);
        set(&mut dirs, Joint::RShoulder, -tl);
        // Arms, in the torso's frame.
        for (k, (s_j, e_j, h_j)) in [
            (Joint::LShoulder, Joint::LElbow, Joint::LHand),
            (Joint::RShoulder, Joint::RElbow, Joint::RHand),
        ]
        .into_iter()
        .enumerate()
        {
            let _ = s_j;
            let side = if k == 0 { tl } else { -tl };
            let a = self.arms[k];
            let w = side * a.azimuth.cos() + tf * a.azimuth.sin();
            let axis = (-u).cross(w);
            let upper = rotate(-u, axis, a.raise);
            let anterior = rotate(tf, axis, a.raise);
            let fore = rotate(upper, upper.cross(anterior), a.flex);
            set(&mut dirs, e_j, upper);
            set(&mut dirs, h_j, fore);
        }
        // Legs, in the pelvis frame.
        let drop = foot_drop(lengths);
        for (k, (k_j, a_j, f_j)) in [
            (Joint::LKnee, Joint::LAnkle, Joint::LFoot),
            (Joint::RKnee, Joint::RAnkle, Joint::RFoot),
        ]
        .into_iter()
        .enumerate()
        {
            let side = if k == 0 { l } else { -l };
            let g = self.legs[k];
            let sag = |phi: f64| -u * phi.cos() + f * phi.sin();
            let abd = |v: DVec3| rotate(v, f, if k == 0 { g.abduct } else { -g.abduct });
            let _ = side;
            let thigh = abd(sag(g.hip_flex));
            let shank = abd(sag(g.hip_flex - g.knee));
            let foot = abd(sag(g.hip_flex - g.knee + FRAC_PI_2 - drop - g.plantar));
            set(&mut dirs, k_j, thigh);
            set(&mut dirs, a_j, shank);
            set(&mut dirs, f_j, foot);
        }
        let bd = BoneDirections {
            root: DVec3::new(self.root_xy.x, self.root_xy.y, 0.0),
            dirs,
        };
        let p = bd.to_positions(lengths);
        // Ground contact: lowest of the balls (at FOOT_BALL_Z) and heels (ankle ~85 mm).
        let low = [
            p.get(Joint::LFoot).z - FOOT_BALL_Z_MM,
            p.get(Joint::RFoot).z - FOOT_BALL_Z_MM,
            p.get(Joint::LAnkle).z - 85.0,
            p.get(Joint::RAnkle).z - 85.0,
        ]
        .into_iter()
        .fold(f64::INFINITY, f64::min);
        p.translated(DVec3::new(0.0, 0.0, -low + self.lift_mm))
    }
}

fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Weight of a segment [t0, t1) with 0.3 s fades.
fn window(t: f64, t0: f64, t1: f64) -> f64 {
    let fade = 0.3;
    smooth((t - t0) / fade) * smooth((t1 - t) / fade)
}

fn tpose(t: f64) -> BodyPose {
    let mut p = BodyPose::tpose(
        DVec2::new(10.0 * (0.7 * t).sin(), 8.0 * (0.5 * t).cos()),
        0.0,
    );
    for a in &mut p.arms {
        a.raise += 0.05 * (1.3 * t).sin();
    }
    p
}

fn walk(t: f64) -> BodyPose {
    let radius = 500.0;
    let speed = 800.0; // mm/s
    let phi = speed * t / radius;
    let root = DVec2::new(radius * phi.cos(), radius * phi.sin());
    let heading = phi + FRAC_PI_2;
    let cycle = 0.95; // gait cycles per second
    let g = TAU * cycle * t;
    let mut p = BodyPose {
        root_xy: root,
        heading,
        lean: 0.06,
        twist: 0.08 * g.sin(),
        ..Default::default()
    };
    for k in 0..2 {
        let ph = g + if k == 0 { 0.0 } else { PI };
        let swing = (ph - 1.0).sin().max(0.0);
        p.legs[k] = LegPose {
            hip_flex: 0.38 * ph.sin(),
            abduct: 0.04,
            knee: 0.12 + 0.95 * swing,
            plantar: 0.25 * (ph + 0.6).sin().max(0.0),
        };
        p.arms[k] = ArmPose {
            raise: 0.12 - 0.35 * ph.sin(),
            azimuth: 1.35,
            flex: 0.35 + 0.2 * (ph - 0.5).sin().max(0.0),
        };
    }
    p
}

fn jacks(t: f64) -> BodyPose {
    let period = 0.9;
    let s = 0.5 - 0.5 * (TAU * t / period).cos();
    let hop = (PI * (2.0 * t / period).fract()).sin();
    let mut p = BodyPose::tpose(DVec2::ZERO, 0.3);
    for k in 0..2 {
        p.arms[k] = ArmPose {
            raise: 0.2 + 2.75 * s,
            azimuth: 0.05,
            flex: 0.15 + 0.15 * s,
        };
        p.legs[k] = LegPose {
            hip_flex: 0.02,
            abduct: 0.05 + 0.22 * s,
            knee: 0.1 + 0.2 * hop,
            plantar: 0.3 * hop,
        };
    }
    p.lift_mm = 60.0 * hop;
    p
}

fn arms(t: f64) -> BodyPose {
    let cycle = 14.0;
    let tc = t % cycle;
    let mut p = BodyPose::tpose(DVec2::ZERO, -0.5);
    let rest = ArmPose {
        raise: 0.25,
        azimuth: 0.3,
        flex: 0.2,
    };
    p.arms = [rest, rest];
    let leg = p.legs[0];
    // Lateral raises.
    let w = window(tc, 0.0, 2.5);
    let s = 0.5 - 0.5 * (TAU * tc / 1.2).cos();
    for a in &mut p.arms {
        a.raise += w * 2.4 * s;
        a.azimuth *= 1.0 - w;
    }
    // Alternating forward raises.
    let w = window(tc, 2.5, 5.0);
    for k in 0..2 {
        let s = 0.5 - 0.5 * (TAU * tc / 1.0 + k as f64 * PI).cos();
        p.arms[k].raise += w * 2.2 * s;
        p.arms[k].azimuth += w * (1.5 - p.arms[k].azimuth);
    }
    // Fast curls.
    let w = window(tc, 5.0, 7.0);
    for k in 0..2 {
        let s = 0.5 - 0.5 * (TAU * tc / 0.7 + k as f64 * PI).cos();
        p.arms[k].flex += w * 2.1 * s;
        p.arms[k].azimuth += w * (1.2 - p.arms[k].azimuth);
    }
    // Arm circles.
    let w = window(tc, 7.0, 9.5);
    let c = TAU * tc / 1.1;
    for a in &mut p.arms {
        a.raise += w * (1.3 + 0.7 * c.sin() - a.raise);
        a.azimuth += w * (0.6 * c.cos());
        a.flex *= 1.0 - w;
    }
    // Wave with the right arm, left hand on the hip.
    let w = window(tc, 9.5, 11.5);
    p.arms[1].raise += w * (2.5 - p.arms[1].raise);
    p.arms[1].azimuth += w * (0.1 - p.arms[1].azimuth);
    p.arms[1].flex += w * (0.9 + 0.5 * (TAU * tc / 0.6).sin() - p.arms[1].flex);
    p.arms[0].raise += w * (0.6 - p.arms[0].raise);
    p.arms[0].flex += w * (1.6 - p.arms[0].flex);
    // Knee raises with punches.
    let w = window(tc, 11.5, 14.0);
    for k in 0..2 {
        let s = (0.5 - 0.5 * (TAU * tc / 1.2 + k as f64 * PI).cos()).powi(2);
        p.legs[k].hip_flex = leg.hip_flex + w * 1.35 * s;
        p.legs[k].knee = leg.knee + w * 1.6 * s;
        let punch = 0.5 - 0.5 * (TAU * tc / 0.6 + k as f64 * PI).cos();
        p.arms[k].raise += w * (1.55 - p.arms[k].raise);
        p.arms[k].azimuth += w * (1.4 - p.arms[k].azimuth);
        p.arms[k].flex += w * (1.8 * (1.0 - punch) - p.arms[k].flex);
    }
    p.twist = 0.25 * window(tc, 11.5, 14.0) * (TAU * tc / 0.6).sin();
    p
}

/// Generates a built-in motion of `seconds` at `rate_hz`.
pub fn generate(name: &str, rate_hz: f64, seconds: f64) -> Option<Motion> {
    let f: fn(f64) -> BodyPose = match name {
        "tpose" => tpose,
        "arms" => arms,
        "walk" => walk,
        "jacks" => jacks,
        _ => return None,
    };
    let lengths = default_lengths();
    let n = ((seconds * rate_hz).ceil() as usize).max(1);
    let frames = (0..n)
        .map(|k| f(k as f64 / rate_hz).to_positions(&lengths))
        .collect();
    Some(Motion {
        name: format!("builtin:{name}"),
        rate_hz,
        lengths,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tpose_geometry() {
        let l = default_lengths();
        let p = BodyPose::tpose(DVec2::ZERO, 0.0).to_positions(&l);
        // Facing +X: left is +Y. Arms horizontal.
        let lh = p.get(Joint::LHand);
        let ls = p.get(Joint::LShoulder);
        assert!(lh.y > 700.0, "{lh}");
        assert!((lh.z - ls.z).abs() < 1e-6);
        assert!(p.get(Joint::RHand).y < -700.0);
        // Feet on the floor.
        assert!(
            (p.get(Joint::LFoot).z - FOOT_BALL_Z_MM).abs() < 1.0,
            "{}",
            p.get(Joint::LFoot).z
        );
        // Stature about 1.74 m (head centre + ~110 mm).
        assert!(
            (p.get(Joint::Head).z - 1630.0).abs() < 40.0,
            "{}",
            p.get(Joint::Head).z
        );
        // Foot points forward.
        assert!(p.get(Joint::LFoot).x > p.get(Joint::LAnkle).x + 100.0);
    }

    #[test]
    fn builtins_keep_lengths_and_touch_the_floor() {
        for name in NAMES {
            let m = generate(name, 30.0, 6.0).unwrap();
            for p in &m.frames {
                for j in Joint::ALL.into_iter().skip(1) {
                    assert!((p.bone_length(j) - m.lengths.get(j)).abs() < 1e-6);
                }
                let low = p.get(Joint::LFoot).z.min(p.get(Joint::RFoot).z);
                assert!(low >= FOOT_BALL_Z_MM - 1e-6, "{name}");
            }
        }
    }

    #[test]
    fn elbow_flexes_forward() {
        let l = default_lengths();
        let mut p = BodyPose::tpose(DVec2::ZERO, 0.0);
        p.arms[0] = ArmPose {
            raise: 0.0,
            azimuth: 0.0,
            flex: FRAC_PI_2,
        };
        let j = p.to_positions(&l);
        let fore = j.get(Joint::LHand) - j.get(Joint::LElbow);
        assert!(fore.x > 240.0, "{fore}");
    }
}
