//! The paper's geometric body model (Lei & Zheng, section II and eqs 1–7).
//!
//! - Skeleton: the root and 17 joints ([`Joint`]); bone lengths fixed once
//!   initialised.
//! - State `X = {x, y, z, θ1..θ17, ψ1..ψ17}` (eq 4): the root position and,
//!   per joint, the direction from its parent as θ (angle from +Z, 0 < θ < π)
//!   and ψ (angle of its XY projection from +X, 0 ≤ ψ < 2π).
//! - Child positions by eqs 1–3: `x = r sinθ cosψ`, `y = r sinθ sinψ`,
//!   `z = r cosθ`, relative to the parent, r the bone length.
//! - Geometry: 12 cylinders (torso, neck, upper arms, forearms, thighs,
//!   shanks, feet) from parent joint to child joint, and a head sphere.
//!   A cylinder's horizontal and vertical rotations α, β relate to the
//!   skeleton angles by eqs 6–7: `θ = β + π/2`, `ψ = 2π − α`.

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use voxcap_core::skeleton::{BoneLengths, JOINT_COUNT, Joint, JointPositions};

/// The 12 cylinders, each from its parent joint to `child`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cylinder {
    Torso,
    Neck,
    LUpperArm,
    LForearm,
    RUpperArm,
    RForearm,
    LThigh,
    LShank,
    LFoot,
    RThigh,
    RShank,
    RFoot,
}

impl Cylinder {
    pub const ALL: [Cylinder; 12] = [
        Cylinder::Torso,
        Cylinder::Neck,
        Cylinder::LUpperArm,
        Cylinder::LForearm,
        Cylinder::RUpperArm,
        Cylinder::RForearm,
        Cylinder::LThigh,
        Cylinder::LShank,
        Cylinder::LFoot,
        Cylinder::RThigh,
        Cylinder::RShank,
        Cylinder::RFoot,
    ];

    /// The joint at the cylinder's far end; the near end is its parent.
    pub fn child(self) -> Joint {
        use Cylinder::*;
        match self {
            Torso => Joint::Breast,
            Neck => Joint::Neck,
            LUpperArm => Joint::LElbow,
            LForearm => Joint::LHand,
            RUpperArm => Joint::RElbow,
            RForearm => Joint::RHand,
            LThigh => Joint::LKnee,
            LShank => Joint::LAnkle,
            LFoot => Joint::LFoot,
            RThigh => Joint::RKnee,
            RShank => Joint::RAnkle,
            RFoot => Joint::RFoot,
        }
    }

    pub fn parent(self) -> Joint {
        self.child()
            .parent()
            .expect("cylinder children are not the root")
    }

    /// The cylinder ending at a joint, if any.
    pub fn ending_at(j: Joint) -> Option<Cylinder> {
        Self::ALL.into_iter().find(|c| c.child() == j)
    }

    pub fn name(self) -> &'static str {
        use Cylinder::*;
        match self {
            Torso => "torso",
            Neck => "neck",
            LUpperArm => "l_upper_arm",
            LForearm => "l_forearm",
            RUpperArm => "r_upper_arm",
            RForearm => "r_forearm",
            LThigh => "l_thigh",
            LShank => "l_shank",
            LFoot => "l_foot",
            RThigh => "r_thigh",
            RShank => "r_shank",
            RFoot => "r_foot",
        }
    }

    pub fn index(self) -> usize {
        Self::ALL.iter().position(|c| *c == self).expect("listed")
    }
}

/// Direction of a bone from the skeleton angles (eqs 1–3 with r = 1).
#[inline]
pub fn direction(theta: f64, psi: f64) -> DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = psi.sin_cos();
    DVec3::new(st * cp, st * sp, ct)
}

/// The skeleton angles (θ ∈ [0, π], ψ ∈ [0, 2π)) of a direction.
#[inline]
pub fn angles(d: DVec3) -> (f64, f64) {
    let d = d.normalize_or(DVec3::Z);
    let theta = d.z.clamp(-1.0, 1.0).acos();
    let psi = d.y.atan2(d.x).rem_euclid(TAU);
    (theta, psi)
}

/// Eqs 6–7: skeleton angles from a cylinder's rotations (α horizontal, β vertical).
#[inline]
pub fn skeleton_from_cylinder(alpha: f64, beta: f64) -> (f64, f64) {
    (beta + PI / 2.0, (TAU - alpha).rem_euclid(TAU))
}

/// The inverse of eqs 6–7: a cylinder's rotations (α, β) from skeleton angles.
#[inline]
pub fn cylinder_from_skeleton(theta: f64, psi: f64) -> (f64, f64) {
    ((TAU - psi).rem_euclid(TAU), theta - PI / 2.0)
}

/// A body's fixed dimensions: bone lengths, cylinder radii, head radius (mm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyProfile {
    /// Bone length per joint (from its parent), by joint name.
    pub lengths: BoneLengths,
    /// Radius of each cylinder, in [`Cylinder::ALL`] order.
    pub radii: [f64; 12],
    pub head_radius: f64,
}

impl BodyProfile {
    pub fn radius(&self, c: Cylinder) -> f64 {
        self.radii[c.index()]
    }

    pub fn length(&self, j: Joint) -> f64 {
        self.lengths.get(j)
    }

    /// Reads a profile file (JSON).
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let p: BodyProfile = serde_json::from_str(&text).map_err(|e| {
            format!(
                "{}: line {} column {}: {e}",
                path.display(),
                e.line(),
                e.column()
            )
        })?;
        p.validate()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(p)
    }

    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        std::fs::write(
            path,
            serde_json::to_string_pretty(self).expect("profile serializes"),
        )
    }

    pub fn validate(&self) -> Result<(), String> {
        for j in Joint::ALL.into_iter().skip(1) {
            let l = self.length(j);
            if !(l.is_finite() && (1.0..=2000.0).contains(&l)) {
                return Err(format!(
                    "bone {}: length {l} mm is not between 1 and 2000",
                    j.name()
                ));
            }
        }
        for c in Cylinder::ALL {
            let r = self.radius(c);
            if !(r.is_finite() && (1.0..=500.0).contains(&r)) {
                return Err(format!(
                    "cylinder {}: radius {r} mm is not between 1 and 500",
                    c.name()
                ));
            }
        }
        if !(self.head_radius.is_finite() && (10.0..=300.0).contains(&self.head_radius)) {
            return Err(format!(
                "head radius {} mm is not between 10 and 300",
                self.head_radius
            ));
        }
        Ok(())
    }
}

/// The state vector X of eq 4.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub root: DVec3,
    /// θ per joint (index 0, the root, unused).
    pub theta: [f64; JOINT_COUNT],
    /// ψ per joint (index 0 unused).
    pub psi: [f64; JOINT_COUNT],
}

impl State {
    /// From joint positions (angles of every bone).
    pub fn from_positions(p: &JointPositions) -> Self {
        let mut s = State {
            root: p.get(Joint::Root),
            theta: [0.0; JOINT_COUNT],
            psi: [0.0; JOINT_COUNT],
        };
        for j in Joint::ALL.into_iter().skip(1) {
            let parent = j.parent().expect("non-root");
            let (t, ps) = angles(p.get(j) - p.get(parent));
            s.theta[j.index()] = t;
            s.psi[j.index()] = ps;
        }
        s
    }

    #[inline]
    pub fn dir(&self, j: Joint) -> DVec3 {
        direction(self.theta[j.index()], self.psi[j.index()])
    }

    pub fn set_dir(&mut self, j: Joint, d: DVec3) {
        let (t, p) = angles(d);
        self.theta[j.index()] = t;
        self.psi[j.index()] = p;
    }

    /// Joint positions by eqs 1–3, parents before children.
    pub fn positions(&self, lengths: &BoneLengths) -> JointPositions {
        let mut out = JointPositions::default();
        out.set(Joint::Root, self.root);
        for j in Joint::ALL.into_iter().skip(1) {
            let parent = j.parent().expect("non-root");
            out.set(j, out.get(parent) + self.dir(j) * lengths.get(j));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eqs_1_to_3_hand_computed() {
        // θ = 90°, ψ = 0: along +X.
        assert!((direction(PI / 2.0, 0.0) - DVec3::X).length() < 1e-12);
        // θ = 90°, ψ = 90°: along +Y.
        assert!((direction(PI / 2.0, PI / 2.0) - DVec3::Y).length() < 1e-12);
        // θ = 0: straight up whatever ψ.
        assert!((direction(0.0, 1.234) - DVec3::Z).length() < 1e-12);
        // θ = 60°, ψ = 45°, r = 100: (100 sin60 cos45, 100 sin60 sin45, 100 cos60).
        let d = direction(PI / 3.0, PI / 4.0) * 100.0;
        let s = 3f64.sqrt() / 2.0 * 100.0 / 2f64.sqrt();
        assert!((d - DVec3::new(s, s, 50.0)).length() < 1e-9, "{d}");
        // Round trip.
        for (t, p) in [(0.3, 0.1), (2.9, 6.2), (PI / 2.0, 3.0)] {
            let (t2, p2) = angles(direction(t, p));
            assert!((t - t2).abs() < 1e-12 && (p - p2).abs() < 1e-12);
        }
    }

    #[test]
    fn eqs_6_and_7_hand_computed() {
        // A horizontal cylinder (β = 0) is θ = 90°; α = 90° horizontal rotation is ψ = 270°.
        let (t, p) = skeleton_from_cylinder(PI / 2.0, 0.0);
        assert!((t - PI / 2.0).abs() < 1e-12);
        assert!((p - 1.5 * PI).abs() < 1e-12);
        // β = −90°: pointing up (θ = 0); α = 0 → ψ = 0 (2π wraps).
        let (t, p) = skeleton_from_cylinder(0.0, -PI / 2.0);
        assert!(t.abs() < 1e-12 && p.abs() < 1e-12);
        for (a, b) in [(0.5, -0.3), (5.0, 1.2)] {
            let (t, p) = skeleton_from_cylinder(a, b);
            let (a2, b2) = cylinder_from_skeleton(t, p);
            assert!((a - a2).abs() < 1e-12 && (b - b2).abs() < 1e-12);
        }
    }

    #[test]
    fn state_round_trip_through_positions() {
        let mut lengths = [0.0; JOINT_COUNT];
        for (i, l) in lengths.iter_mut().enumerate().skip(1) {
            *l = 100.0 + i as f64 * 10.0;
        }
        let lengths = BoneLengths(lengths);
        let mut s = State {
            root: DVec3::new(10.0, -20.0, 900.0),
            theta: [0.0; JOINT_COUNT],
            psi: [0.0; JOINT_COUNT],
        };
        for j in 1..JOINT_COUNT {
            s.theta[j] = 0.1 + j as f64 * 0.15;
            s.psi[j] = (j as f64 * 0.7).rem_euclid(TAU);
        }
        let p = s.positions(&lengths);
        let back = State::from_positions(&p);
        for j in 1..JOINT_COUNT {
            assert!((back.theta[j] - s.theta[j]).abs() < 1e-9);
            assert!((back.psi[j] - s.psi[j]).abs() < 1e-9);
        }
        for j in Joint::ALL.into_iter().skip(1) {
            assert!((p.bone_length(j) - lengths.get(j)).abs() < 1e-9);
        }
    }

    #[test]
    fn twelve_cylinders_and_a_head() {
        assert_eq!(Cylinder::ALL.len(), 12);
        for c in Cylinder::ALL {
            assert_eq!(Cylinder::ending_at(c.child()), Some(c));
        }
        // Bones without a cylinder: the girdle (hips, shoulders) and the head's (a sphere).
        let none: Vec<Joint> = Joint::ALL
            .into_iter()
            .skip(1)
            .filter(|j| Cylinder::ending_at(*j).is_none())
            .collect();
        assert_eq!(
            none,
            vec![
                Joint::Head,
                Joint::LShoulder,
                Joint::RShoulder,
                Joint::LHip,
                Joint::RHip
            ]
        );
    }
}
