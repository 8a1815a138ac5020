//! VMC protocol (Virtual Motion Capture, protocol.vmc.info): the pose as the
//! OSC bundle a "Performer" sends to avatar tools ("Marionettes") over UDP,
//! by default to port 39539.
//!
//! Per pose one bundle:
//! - `/VMC/Ext/Root/Pos  s"root" p.xyz q.xyzw` — the avatar root, at the origin;
//! - `/VMC/Ext/Bone/Pos  s<HumanBodyBones name> p.xyz q.xyzw` per bone — local
//!   position and rotation relative to the parent bone, the rest being the
//!   T-pose with identity rotations (VRM's normalised humanoid);
//! - `/VMC/Ext/OK i1` (a model is loaded) and `/VMC/Ext/T f<seconds>` (the
//!   exposure time).
//!
//! VMC is Unity's frame: metres, Y up, left-handed, the avatar facing +Z. The
//! rest pose of [`Hierarchy`] (facing −Y, left +X, Z up) maps onto it by the
//! reflection `(x, y, z) → (−x, z, −y)`, under which a rotation's quaternion
//! `(w; x, y, z)` becomes `(w; x, −z, y)`.

use super::osc::{Arg, Message};
use crate::export::kinematics::Hierarchy;
use glam::{DQuat, DVec3};
use voxcap_core::skeleton::{BoneLengths, JOINT_COUNT, Joint, JointPositions};

/// (HumanBodyBones name, hierarchy node, parent bone in this table).
/// A bone without a node keeps its parent's rotation (identity local).
const BONES: [(&str, Option<&str>, Option<usize>); SENT] = [
    ("Hips", Some("root"), None),
    ("Spine", Some("root_breast"), Some(0)),
    ("Chest", Some("breast"), Some(1)),
    ("Neck", Some("breast_neck"), Some(2)),
    ("Head", Some("neck"), Some(3)),
    ("LeftShoulder", Some("breast_l_shoulder"), Some(2)),
    ("LeftUpperArm", Some("l_shoulder"), Some(5)),
    ("LeftLowerArm", Some("l_elbow"), Some(6)),
    ("LeftHand", None, Some(7)),
    ("RightShoulder", Some("breast_r_shoulder"), Some(2)),
    ("RightUpperArm", Some("r_shoulder"), Some(9)),
    ("RightLowerArm", Some("r_elbow"), Some(10)),
    ("RightHand", None, Some(11)),
    ("LeftUpperLeg", Some("l_hip"), Some(0)),
    ("LeftLowerLeg", Some("l_knee"), Some(13)),
    ("LeftFoot", Some("l_ankle"), Some(14)),
    ("RightUpperLeg", Some("r_hip"), Some(0)),
    ("RightLowerLeg", Some("r_knee"), Some(16)),
    ("RightFoot", Some("r_ankle"), Some(17)),
];

/// Bones sent.
const SENT: usize = 19;

/// World point (mm) → Unity (m).
pub fn unity_point(p_mm: DVec3) -> DVec3 {
    DVec3::new(-p_mm.x, p_mm.z, -p_mm.y) / 1000.0
}

/// World rotation → Unity rotation.
pub fn unity_rotation(q: DQuat) -> DQuat {
    DQuat::from_xyzw(q.x, -q.z, q.y, q.w)
}

/// Builds VMC bundles from poses.
pub struct VmcEncoder {
    hierarchy: Hierarchy,
    node_of: [Option<usize>; SENT],
    /// Where each bone sits (for local positions).
    joint_of: [Joint; SENT],
}

impl Default for VmcEncoder {
    fn default() -> Self {
        Self::new()
    }
}

impl VmcEncoder {
    pub fn new() -> Self {
        // Rotations do not depend on the bone lengths.
        let hierarchy = Hierarchy::new(BoneLengths([1.0; JOINT_COUNT]));
        let mut node_of = [None; SENT];
        let mut joint_of = [Joint::Root; SENT];
        for (i, (name, node, parent)) in BONES.iter().enumerate() {
            node_of[i] = node.map(|n| {
                hierarchy
                    .nodes
                    .iter()
                    .position(|x| x.name == n)
                    .unwrap_or_else(|| panic!("VMC table names node {n} for {name}"))
            });
            joint_of[i] = match node_of[i] {
                Some(k) => hierarchy.nodes[k].at,
                // A bone without a node sits at the end of its parent's bone.
                None => match parent
                    .and_then(|p| node_of[p])
                    .map(|k| hierarchy.nodes[k].kind)
                {
                    Some(crate::export::kinematics::NodeKind::Bone { child }) => child,
                    _ => Joint::Root,
                },
            };
        }
        Self {
            hierarchy,
            node_of,
            joint_of,
        }
    }

    /// The messages of one pose.
    pub fn messages(&self, joints: &JointPositions, t_s: f64) -> Vec<Message> {
        let g = self.hierarchy.global_rotations(joints);
        let mut global = [DQuat::IDENTITY; SENT];
        let mut out = Vec::with_capacity(SENT + 3);
        out.push(Message::new(
            "/VMC/Ext/Root/Pos",
            pose_args("root", DVec3::ZERO, DQuat::IDENTITY),
        ));
        for i in 0..SENT {
            let (name, _, parent) = BONES[i];
            let (pg, ppos) = match parent {
                Some(p) => (global[p], joints.get(self.joint_of[p])),
                None => (DQuat::IDENTITY, DVec3::ZERO),
            };
            global[i] = self.node_of[i].map(|k| g[k]).unwrap_or(pg);
            let local_q = unity_rotation(pg.inverse() * global[i]).normalize();
            let at = joints.get(self.joint_of[i]);
            let local_p = match parent {
                Some(_) => unity_point(pg.inverse() * (at - ppos)),
                None => unity_point(at),
            };
            out.push(Message::new(
                "/VMC/Ext/Bone/Pos",
                pose_args(name, local_p, local_q),
            ));
        }
        out.push(Message::new("/VMC/Ext/OK", vec![Arg::I32(1)]));
        out.push(Message::new("/VMC/Ext/T", vec![Arg::F32(t_s as f32)]));
        out
    }
}

fn pose_args(name: &str, p: DVec3, q: DQuat) -> Vec<Arg> {
    vec![
        Arg::Str(name.to_string()),
        Arg::F32(p.x as f32),
        Arg::F32(p.y as f32),
        Arg::F32(p.z as f32),
        Arg::F32(q.x as f32),
        Arg::F32(q.y as f32),
        Arg::F32(q.z as f32),
        Arg::F32(q.w as f32),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn reflection_maps_rotations_consistently() {
        let c = DMat3::from_cols(
            DVec3::new(-1.0, 0.0, 0.0),
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(0.0, 1.0, 0.0),
        );
        assert!(
            (c * DVec3::new(1.0, 2.0, 3.0) - unity_point(DVec3::new(1000.0, 2000.0, 3000.0)))
                .length()
                < 1e-12
        );
        for (axis, a) in [
            (DVec3::X, 0.4),
            (DVec3::new(1.0, 2.0, -0.5).normalize(), 1.3),
        ] {
            let q = DQuat::from_axis_angle(axis, a);
            let expect = c * DMat3::from_quat(q) * c.transpose();
            let got = DMat3::from_quat(unity_rotation(q));
            assert!(
                (expect - got)
                    .to_cols_array()
                    .iter()
                    .all(|v| v.abs() < 1e-12)
            );
        }
    }

    /// Rebuilds world positions from the bundle's local rotations along the
    /// limb chains: the rotations carry the pose.
    #[test]
    fn local_rotations_rebuild_the_limbs() {
        let lengths = BoneLengths([300.0; JOINT_COUNT]);
        let mut s = crate::body::State {
            root: DVec3::new(0.0, 0.0, 1000.0),
            theta: [0.0; JOINT_COUNT],
            psi: [0.0; JOINT_COUNT],
        };
        for j in 1..JOINT_COUNT {
            s.theta[j] = 0.3 + 0.17 * j as f64;
            s.psi[j] = 0.5 * j as f64;
        }
        let p = s.positions(&lengths);
        let enc = VmcEncoder::new();
        let msgs = enc.messages(&p, 1.0);
        let rot = |name: &str| {
            let m = msgs
                .iter()
                .find(|m| m.args.first() == Some(&Arg::Str(name.into())))
                .unwrap();
            let f: Vec<f64> = m.args[4..8]
                .iter()
                .map(|a| match a {
                    Arg::F32(v) => *v as f64,
                    _ => 0.0,
                })
                .collect();
            DQuat::from_xyzw(f[0], f[1], f[2], f[3])
        };
        // Left arm: Hips · Spine · Chest · LeftShoulder · LeftUpperArm, applied
        // to the upper arm's rest direction in Unity (−X: the avatar's left),
        // gives the upper arm's direction.
        let g =
            rot("Hips") * rot("Spine") * rot("Chest") * rot("LeftShoulder") * rot("LeftUpperArm");
        let d = g * DVec3::NEG_X;
        let want = unity_point(p.get(Joint::LElbow) - p.get(Joint::LShoulder)).normalize();
        assert!((d - want).length() < 1e-5, "{d} vs {want}");
        let g = rot("Hips") * rot("LeftUpperLeg") * rot("LeftLowerLeg");
        let want = unity_point(p.get(Joint::LAnkle) - p.get(Joint::LKnee)).normalize();
        assert!((g * DVec3::NEG_Y - want).length() < 1e-5);
    }
}
