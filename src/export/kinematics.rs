//! Joint positions → a rotation hierarchy (what BVH and VMC carry).
//!
//! The tracker's skeleton gives every bone its own direction (eqs 1–3), so
//! the two joints with several children (`root`: both hips and the spine;
//! `breast`: the neck and both shoulders) are not rigid. A rotation
//! hierarchy can still reproduce the positions exactly: each such joint gets
//! one frame built from its children (pelvis, chest) and each of its bones a
//! zero-offset *branch* node whose rotation swings that bone alone. Every
//! other node sits on a skeleton joint and its rotation is the shortest
//! swing of its one bone from the rest pose, relative to its parent.
//!
//! Rest pose: a T-pose in the world frame facing −Y, so the person's left
//! is +X and up is +Z; legs straight down, arms straight out.

use glam::{DMat3, DQuat, DVec3};
use voxcap_core::skeleton::{BoneLengths, Joint, JointPositions};

/// Unit direction of the bone ending at `j` in the rest pose (world frame).
pub fn rest_dir(j: Joint) -> DVec3 {
    use Joint::*;
    match j {
        Root => DVec3::ZERO,
        Breast | Neck | Head => DVec3::Z,
        LHip | LShoulder | LElbow | LHand => DVec3::X,
        RHip | RShoulder | RElbow | RHand => DVec3::NEG_X,
        LKnee | LAnkle | RKnee | RAnkle => DVec3::NEG_Z,
        LFoot | RFoot => DVec3::NEG_Y,
    }
}

/// What a node's rotation is made from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeKind {
    /// A joint with several children: a frame from two of its bones
    /// (`x`: from the right child to the left child, `z`: the up child).
    Frame {
        left: Joint,
        right: Joint,
        up: Joint,
    },
    /// The bone from the node's location to `child`, swung from its rest direction.
    Bone { child: Joint },
}

/// A node of the hierarchy.
#[derive(Clone, Debug)]
pub struct Node {
    /// Name in BVH files (skeleton joint names; branches `from_to`).
    pub name: String,
    /// The skeleton joint the node sits on.
    pub at: Joint,
    pub parent: Option<usize>,
    pub kind: NodeKind,
    /// Rest offset from the parent node, mm, world axes.
    pub offset_mm: DVec3,
    /// For a node whose bone ends at a leaf joint: that bone's rest vector, mm.
    pub end_mm: Option<DVec3>,
}

/// The hierarchy for one set of bone lengths.
#[derive(Clone, Debug)]
pub struct Hierarchy {
    pub nodes: Vec<Node>,
    pub lengths: BoneLengths,
}

fn is_leaf(j: Joint) -> bool {
    j.children().next().is_none()
}

impl Hierarchy {
    pub fn new(lengths: BoneLengths) -> Self {
        let mut h = Self {
            nodes: Vec::new(),
            lengths,
        };
        h.add_joint(Joint::Root, None, DVec3::ZERO);
        h
    }

    /// Adds the node(s) sitting on joint `j` whose parent node is `parent`.
    fn add_joint(&mut self, j: Joint, parent: Option<usize>, offset_mm: DVec3) {
        let children: Vec<Joint> = j.children().collect();
        match children.len() {
            0 => {}
            1 => {
                let child = children[0];
                let idx = self.push(
                    j.name().to_string(),
                    j,
                    parent,
                    NodeKind::Bone { child },
                    offset_mm,
                );
                self.descend(idx, child);
            }
            _ => {
                let (left, right, up) = match j {
                    Joint::Root => (Joint::LHip, Joint::RHip, Joint::Breast),
                    Joint::Breast => (Joint::LShoulder, Joint::RShoulder, Joint::Neck),
                    other => unreachable!("{other:?} has one child"),
                };
                let frame = self.push(
                    j.name().to_string(),
                    j,
                    parent,
                    NodeKind::Frame { left, right, up },
                    offset_mm,
                );
                for child in children {
                    let name = format!("{}_{}", j.name(), child.name());
                    let b = self.push(name, j, Some(frame), NodeKind::Bone { child }, DVec3::ZERO);
                    self.descend(b, child);
                }
            }
        }
    }

    /// After a bone node `idx` whose bone ends at `child`: the child's nodes or an end site.
    fn descend(&mut self, idx: usize, child: Joint) {
        let v = rest_dir(child) * self.lengths.get(child);
        if is_leaf(child) {
            self.nodes[idx].end_mm = Some(v);
        } else {
            self.add_joint(child, Some(idx), v);
        }
    }

    fn push(
        &mut self,
        name: String,
        at: Joint,
        parent: Option<usize>,
        kind: NodeKind,
        offset_mm: DVec3,
    ) -> usize {
        self.nodes.push(Node {
            name,
            at,
            parent,
            kind,
            offset_mm,
            end_mm: None,
        });
        self.nodes.len() - 1
    }

    /// Global rotation (world frame, from the rest pose) of every node for one pose.
    pub fn global_rotations(&self, p: &JointPositions) -> Vec<DQuat> {
        let mut out: Vec<DQuat> = Vec::with_capacity(self.nodes.len());
        for n in &self.nodes {
            let parent = n.parent.map(|i| out[i]).unwrap_or(DQuat::IDENTITY);
            let q = match n.kind {
                NodeKind::Frame { left, right, up } => {
                    frame_rotation(p.get(left) - p.get(right), p.get(up) - p.get(n.at))
                        .unwrap_or(parent)
                }
                NodeKind::Bone { child } => {
                    let from = parent * rest_dir(child);
                    let to = (p.get(child) - p.get(n.at)).normalize_or_zero();
                    if to == DVec3::ZERO {
                        parent
                    } else {
                        (swing(from, to) * parent).normalize()
                    }
                }
            };
            out.push(q);
        }
        out
    }

    /// Rotation of every node relative to its parent node.
    pub fn local_rotations(&self, p: &JointPositions) -> Vec<DQuat> {
        let g = self.global_rotations(p);
        self.nodes
            .iter()
            .zip(&g)
            .map(|(n, q)| match n.parent {
                Some(i) => (g[i].inverse() * *q).normalize(),
                None => *q,
            })
            .collect()
    }

    /// Forward kinematics: joint positions from the root position and local rotations.
    pub fn positions(&self, root_mm: DVec3, local: &[DQuat]) -> JointPositions {
        let mut global = vec![DQuat::IDENTITY; self.nodes.len()];
        let mut at = vec![DVec3::ZERO; self.nodes.len()];
        let mut out = JointPositions::default();
        for (i, n) in self.nodes.iter().enumerate() {
            let (pg, pp) = match n.parent {
                Some(k) => (global[k], at[k]),
                None => (DQuat::IDENTITY, root_mm),
            };
            at[i] = pp + pg * n.offset_mm;
            global[i] = pg * local[i];
            out.set(n.at, at[i]);
            if let (Some(e), NodeKind::Bone { child }) = (n.end_mm, n.kind) {
                out.set(child, at[i] + global[i] * e);
            }
        }
        out
    }
}

/// The shortest rotation taking unit `from` onto unit `to` (stable near 180°).
fn swing(from: DVec3, to: DVec3) -> DQuat {
    DQuat::from_rotation_arc(from.normalize(), to)
}

/// The rotation taking the rest frame (X right-to-left, Z up) onto the frame of
/// `x` and `z` (z made orthogonal to x); `None` when they are degenerate.
fn frame_rotation(x: DVec3, z: DVec3) -> Option<DQuat> {
    let e1 = x.try_normalize()?;
    let e3 = (z - e1 * z.dot(e1)).try_normalize()?;
    let e2 = e3.cross(e1);
    Some(DQuat::from_mat3(&DMat3::from_cols(e1, e2, e3)).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::State;

    pub(crate) fn random_pose(seed: u64) -> (BoneLengths, JointPositions) {
        let mut rng = voxcap_core::rng::Rng::new(seed);
        let mut l = [0.0; 18];
        for v in l.iter_mut().skip(1) {
            *v = 80.0 + 400.0 * rng.next_f64();
        }
        let lengths = BoneLengths(l);
        let mut s = State {
            root: DVec3::new(100.0, -50.0, 950.0),
            theta: [0.0; 18],
            psi: [0.0; 18],
        };
        for j in 1..18 {
            s.theta[j] = std::f64::consts::PI * rng.next_f64();
            s.psi[j] = std::f64::consts::TAU * rng.next_f64();
        }
        (lengths, s.positions(&lengths))
    }

    #[test]
    fn rotations_reproduce_positions() {
        for seed in 0..50 {
            let (lengths, p) = random_pose(seed);
            let h = Hierarchy::new(lengths);
            let local = h.local_rotations(&p);
            let back = h.positions(p.get(Joint::Root), &local);
            for j in Joint::ALL {
                let e = (back.get(j) - p.get(j)).length();
                assert!(e < 1e-6, "seed {seed} {j:?}: {e} mm");
            }
        }
    }

    #[test]
    fn rest_pose_is_identity() {
        let lengths = BoneLengths([300.0; 18]);
        let h = Hierarchy::new(lengths);
        let rest = h.positions(
            DVec3::new(0.0, 0.0, 1000.0),
            &vec![DQuat::IDENTITY; h.nodes.len()],
        );
        for q in h.local_rotations(&rest) {
            assert!(q.angle_between(DQuat::IDENTITY) < 1e-9, "{q:?}");
        }
        assert!(rest.get(Joint::LHand).x > 0.0 && rest.get(Joint::RFoot).z < 1000.0);
    }

    #[test]
    fn every_joint_has_a_node_or_end_site() {
        let h = Hierarchy::new(BoneLengths([100.0; 18]));
        for j in Joint::ALL {
            let placed = h.nodes.iter().any(|n| n.at == j)
                || h.nodes
                    .iter()
                    .any(|n| n.end_mm.is_some() && n.kind == NodeKind::Bone { child: j });
            assert!(placed, "{j:?}");
        }
        // Root frame + 3 branches, breast frame + 3 branches, and the limb joints.
        assert_eq!(h.nodes.len(), 19);
    }
}
