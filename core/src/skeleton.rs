//! The paper's skeleton: a root and 17 joints in a tree (Lei & Zheng, Fig. 3).
//!
//! The root has three children (left hip, breast, right hip); every other
//! joint hangs from one parent. Joint definitions, used by the renderer, the
//! BVH importer and the tracker alike (see `docs/skeleton.md`):
//!
//! | joint | definition |
//! |---|---|
//! | `root` | pelvis centre: midpoint of the two hip joint centres |
//! | `breast` | top of the thoracic spine, between the shoulders: midpoint of the two shoulder joint centres |
//! | `neck` | top of the neck (base of the skull) |
//! | `head` | centre of the head |
//! | `*_shoulder`, `*_elbow` | joint centres |
//! | `*_hand` | wrist joint centre |
//! | `*_hip`, `*_knee`, `*_ankle` | joint centres |
//! | `*_foot` | ball of the foot (metatarsophalangeal joint) |

use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Number of joints including the root.
pub const JOINT_COUNT: usize = 18;

/// The 18 joints, in an order where every parent precedes its children.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Joint {
    Root = 0,
    Breast,
    Neck,
    Head,
    LShoulder,
    LElbow,
    LHand,
    RShoulder,
    RElbow,
    RHand,
    LHip,
    LKnee,
    LAnkle,
    LFoot,
    RHip,
    RKnee,
    RAnkle,
    RFoot,
}

impl Joint {
    pub const ALL: [Joint; JOINT_COUNT] = [
        Joint::Root,
        Joint::Breast,
        Joint::Neck,
        Joint::Head,
        Joint::LShoulder,
        Joint::LElbow,
        Joint::LHand,
        Joint::RShoulder,
        Joint::RElbow,
        Joint::RHand,
        Joint::LHip,
        Joint::LKnee,
        Joint::LAnkle,
        Joint::LFoot,
        Joint::RHip,
        Joint::RKnee,
        Joint::RAnkle,
        Joint::RFoot,
    ];

    pub const NAMES: [&'static str; JOINT_COUNT] = [
        "root",
        "breast",
        "neck",
        "head",
        "l_shoulder",
        "l_elbow",
        "l_hand",
        "r_shoulder",
        "r_elbow",
        "r_hand",
        "l_hip",
        "l_knee",
        "l_ankle",
        "l_foot",
        "r_hip",
        "r_knee",
        "r_ankle",
        "r_foot",
    ];

    #[inline]
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(i: usize) -> Option<Joint> {
        Self::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        Self::NAMES[self.index()]
    }

    pub fn from_name(name: &str) -> Option<Joint> {
        Self::NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| Self::ALL[i])
    }

    /// The parent joint (`None` for the root).
    pub fn parent(self) -> Option<Joint> {
        use Joint::*;
        Some(match self {
            Root => return None,
            Breast | LHip | RHip => Root,
            Neck | LShoulder | RShoulder => Breast,
            Head => Neck,
            LElbow => LShoulder,
            LHand => LElbow,
            RElbow => RShoulder,
            RHand => RElbow,
            LKnee => LHip,
            LAnkle => LKnee,
            LFoot => LAnkle,
            RKnee => RHip,
            RAnkle => RKnee,
            RFoot => RAnkle,
        })
    }

    pub fn children(self) -> impl Iterator<Item = Joint> {
        Self::ALL
            .into_iter()
            .filter(move |j| j.parent() == Some(self))
    }

    /// The mirror joint (left ↔ right); central joints map to themselves.
    pub fn mirror(self) -> Joint {
        use Joint::*;
        match self {
            LShoulder => RShoulder,
            LElbow => RElbow,
            LHand => RHand,
            RShoulder => LShoulder,
            RElbow => LElbow,
            RHand => LHand,
            LHip => RHip,
            LKnee => RKnee,
            LAnkle => RAnkle,
            LFoot => RFoot,
            RHip => LHip,
            RKnee => LKnee,
            RAnkle => LAnkle,
            RFoot => LFoot,
            other => other,
        }
    }

    /// The bones: every (parent, child) pair, in joint order.
    pub fn bones() -> impl Iterator<Item = (Joint, Joint)> {
        Self::ALL
            .into_iter()
            .filter_map(|j| j.parent().map(|p| (p, j)))
    }
}

/// Positions of the 18 joints in the world frame, mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointPositions(pub [DVec3; JOINT_COUNT]);

impl Default for JointPositions {
    fn default() -> Self {
        Self([DVec3::ZERO; JOINT_COUNT])
    }
}

impl JointPositions {
    #[inline]
    pub fn get(&self, j: Joint) -> DVec3 {
        self.0[j.index()]
    }

    #[inline]
    pub fn set(&mut self, j: Joint, p: DVec3) {
        self.0[j.index()] = p;
    }

    /// Length of the bone from `j`'s parent to `j` (0 for the root).
    pub fn bone_length(&self, j: Joint) -> f64 {
        j.parent()
            .map(|p| (self.get(j) - self.get(p)).length())
            .unwrap_or(0.0)
    }

    pub fn translated(&self, by: DVec3) -> Self {
        let mut out = *self;
        for p in out.0.iter_mut() {
            *p += by;
        }
        out
    }

    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|p| p.is_finite())
    }

    /// As a name → [x, y, z] map (the JSON form used everywhere).
    pub fn to_map(&self) -> BTreeMap<String, [f64; 3]> {
        Joint::ALL
            .iter()
            .map(|j| (j.name().to_string(), self.get(*j).to_array()))
            .collect()
    }

    /// From a name → [x, y, z] map; every joint must be present.
    pub fn from_map(map: &BTreeMap<String, [f64; 3]>) -> Result<Self, String> {
        let mut out = Self::default();
        for j in Joint::ALL {
            let v = map
                .get(j.name())
                .ok_or_else(|| format!("joint \"{}\" missing", j.name()))?;
            out.set(j, DVec3::from_array(*v));
        }
        for k in map.keys() {
            if Joint::from_name(k).is_none() {
                return Err(format!("unknown joint \"{k}\""));
            }
        }
        if !out.is_finite() {
            return Err("joint coordinates must be finite".into());
        }
        Ok(out)
    }
}

/// JSON form: `{"root": [x, y, z], ...}`.
impl Serialize for JointPositions {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(JOINT_COUNT))?;
        for j in Joint::ALL {
            m.serialize_entry(j.name(), &self.get(j).to_array())?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for JointPositions {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let map = BTreeMap::<String, [f64; 3]>::deserialize(d)?;
        Self::from_map(&map).map_err(serde::de::Error::custom)
    }
}

/// Fixed bone lengths, mm: `lengths[j]` is the distance from `j`'s parent to `j` (0 for the root).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoneLengths(pub [f64; JOINT_COUNT]);

impl BoneLengths {
    #[inline]
    pub fn get(&self, j: Joint) -> f64 {
        self.0[j.index()]
    }

    /// The lengths of a posed skeleton.
    pub fn of(p: &JointPositions) -> Self {
        let mut l = [0.0; JOINT_COUNT];
        for j in Joint::ALL {
            l[j.index()] = p.bone_length(j);
        }
        Self(l)
    }

    /// Per-bone median over many poses.
    pub fn median_of(poses: &[JointPositions]) -> Self {
        let mut l = [0.0; JOINT_COUNT];
        for j in Joint::ALL.into_iter().skip(1) {
            let mut v: Vec<f64> = poses.iter().map(|p| p.bone_length(j)).collect();
            v.sort_by(f64::total_cmp);
            l[j.index()] = if v.is_empty() { 0.0 } else { v[v.len() / 2] };
        }
        Self(l)
    }
}

/// A pose as the paper parameterises it: the root position and, for each
/// other joint, the unit direction from its parent (eqs 1–3 turn the
/// direction's angles θ, ψ and the bone length into the child's position).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoneDirections {
    pub root: DVec3,
    /// `dirs[j]`: unit vector from `j`'s parent to `j` (index 0 unused).
    pub dirs: [DVec3; JOINT_COUNT],
}

impl BoneDirections {
    pub fn from_positions(p: &JointPositions) -> Self {
        let mut dirs = [DVec3::Z; JOINT_COUNT];
        for j in Joint::ALL.into_iter().skip(1) {
            let parent = j.parent().expect("non-root");
            let d = p.get(j) - p.get(parent);
            dirs[j.index()] = d.try_normalize().unwrap_or(DVec3::Z);
        }
        Self {
            root: p.get(Joint::Root),
            dirs,
        }
    }

    /// Forward kinematics: positions from directions and fixed lengths.
    pub fn to_positions(&self, lengths: &BoneLengths) -> JointPositions {
        let mut out = JointPositions::default();
        out.set(Joint::Root, self.root);
        for j in Joint::ALL.into_iter().skip(1) {
            let parent = j.parent().expect("non-root");
            let p = out.get(parent) + self.dirs[j.index()] * lengths.get(j);
            out.set(j, p);
        }
        out
    }

    /// Blends two poses: root lerped, each direction slerped, weight `w` of `other`.
    pub fn blend(&self, other: &BoneDirections, w: f64) -> BoneDirections {
        let mut dirs = self.dirs;
        for (d, o) in dirs.iter_mut().zip(other.dirs.iter()) {
            *d = slerp_unit(*d, *o, w);
        }
        BoneDirections {
            root: self.root.lerp(other.root, w),
            dirs,
        }
    }
}

/// Spherical interpolation between unit vectors.
pub fn slerp_unit(a: DVec3, b: DVec3, w: f64) -> DVec3 {
    let dot = a.dot(b).clamp(-1.0, 1.0);
    if dot > 0.9995 {
        return a.lerp(b, w).normalize();
    }
    let theta = dot.acos();
    if theta > std::f64::consts::PI - 1e-6 {
        // Opposite: rotate through any perpendicular.
        let perp = a.any_orthonormal_vector();
        let half = if w < 0.5 {
            slerp_unit(a, perp, w * 2.0)
        } else {
            slerp_unit(perp, b, w * 2.0 - 1.0)
        };
        return half;
    }
    let s = theta.sin();
    (a * ((1.0 - w) * theta).sin() / s + b * (w * theta).sin() / s).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topology_matches_the_paper() {
        let root_children: Vec<_> = Joint::Root.children().collect();
        assert_eq!(root_children, vec![Joint::Breast, Joint::LHip, Joint::RHip]);
        assert_eq!(Joint::bones().count(), 17);
        for j in Joint::ALL {
            if let Some(p) = j.parent() {
                assert!(p.index() < j.index(), "{j:?} before its parent");
            }
            assert_eq!(Joint::from_name(j.name()), Some(j));
            assert_eq!(j.mirror().mirror(), j);
        }
    }

    #[test]
    fn json_round_trip_and_errors() {
        let mut p = JointPositions::default();
        for (i, j) in Joint::ALL.iter().enumerate() {
            p.set(*j, DVec3::new(i as f64, 2.0 * i as f64, -1.5));
        }
        let s = serde_json::to_string(&p).unwrap();
        let back: JointPositions = serde_json::from_str(&s).unwrap();
        assert_eq!(back, p);
        let bad = s.replace("\"l_knee\"", "\"l_kneee\"");
        let e = serde_json::from_str::<JointPositions>(&bad).unwrap_err();
        assert!(e.to_string().contains("l_knee"), "{e}");
    }
}
