//! Joint maps: how the 18 joints of the paper's skeleton are found in a BVH
//! hierarchy. Built-in maps cover the CMU database (cgspeed BVH conversion
//! and the original ASF-derived names) and the common Hips/Spine/LeftUpLeg/
//! LeftArm naming (Mixamo and most DCC exports); a TOML map file covers the
//! rest:
//!
//! ```toml
//! name = "my-rig"
//! [joints]
//! root = { mid = ["LeftUpLeg", "RightUpLeg"] }
//! breast = { mid = ["LeftArm", "RightArm"] }
//! neck = "Head"
//! head = { lerp = ["Head", "Head/end", 0.5] }   # "X/end" is X's End Site
//! l_hand = "LeftHand"
//! # ... every one of the 18 joints
//! ```

use super::bvh::Bvh;
use glam::DVec3;
use serde::Deserialize;
use std::collections::BTreeMap;
use voxcap_core::skeleton::{JOINT_COUNT, Joint, JointPositions};

/// Where one of our joints is in the BVH.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum JointSource {
    /// A BVH joint's (or `NAME/end` end site's) position.
    Joint(String),
    /// The midpoint of two.
    Mid { mid: [String; 2] },
    /// `a + t (b − a)`.
    Lerp { lerp: (String, String, f64) },
}

#[derive(Clone, Debug, PartialEq)]
pub struct JointMap {
    pub name: String,
    pub sources: Vec<JointSource>,
}

type Table = [(&'static str, &'static str); JOINT_COUNT];

/// Built-in maps: (name, one source per joint in [`Joint::ALL`] order).
/// `a+b` is the midpoint, `a>b` the point half way from a to b.
pub const BUILTIN: [(&str, Table); 3] = [
    (
        "cmu-cgspeed",
        [
            ("root", "LeftHip+RightHip"),
            ("breast", "LeftShoulder+RightShoulder"),
            ("neck", "Head"),
            ("head", "Head>Head/end"),
            ("l_shoulder", "LeftShoulder"),
            ("l_elbow", "LeftElbow"),
            ("l_hand", "LeftWrist"),
            ("r_shoulder", "RightShoulder"),
            ("r_elbow", "RightElbow"),
            ("r_hand", "RightWrist"),
            ("l_hip", "LeftHip"),
            ("l_knee", "LeftKnee"),
            ("l_ankle", "LeftAnkle"),
            ("l_foot", "LeftToe"),
            ("r_hip", "RightHip"),
            ("r_knee", "RightKnee"),
            ("r_ankle", "RightAnkle"),
            ("r_foot", "RightToe"),
        ],
    ),
    (
        "cmu-asf",
        [
            ("root", "lfemur+rfemur"),
            ("breast", "lhumerus+rhumerus"),
            ("neck", "head"),
            ("head", "head>head/end"),
            ("l_shoulder", "lhumerus"),
            ("l_elbow", "lradius"),
            ("l_hand", "lwrist"),
            ("r_shoulder", "rhumerus"),
            ("r_elbow", "rradius"),
            ("r_hand", "rwrist"),
            ("l_hip", "lfemur"),
            ("l_knee", "ltibia"),
            ("l_ankle", "lfoot"),
            ("l_foot", "ltoes"),
            ("r_hip", "rfemur"),
            ("r_knee", "rtibia"),
            ("r_ankle", "rfoot"),
            ("r_foot", "rtoes"),
        ],
    ),
    (
        "common",
        [
            ("root", "LeftUpLeg+RightUpLeg"),
            ("breast", "LeftArm+RightArm"),
            ("neck", "Head"),
            ("head", "Head>HeadTop_End|Head/end"),
            ("l_shoulder", "LeftArm"),
            ("l_elbow", "LeftForeArm"),
            ("l_hand", "LeftHand"),
            ("r_shoulder", "RightArm"),
            ("r_elbow", "RightForeArm"),
            ("r_hand", "RightHand"),
            ("l_hip", "LeftUpLeg"),
            ("l_knee", "LeftLeg"),
            ("l_ankle", "LeftFoot"),
            ("l_foot", "LeftToeBase"),
            ("r_hip", "RightUpLeg"),
            ("r_knee", "RightLeg"),
            ("r_ankle", "RightFoot"),
            ("r_foot", "RightToeBase"),
        ],
    ),
];

fn parse_source(s: &str) -> JointSource {
    if let Some((a, b)) = s.split_once('+') {
        JointSource::Mid {
            mid: [a.to_string(), b.to_string()],
        }
    } else if let Some((a, b)) = s.split_once('>') {
        JointSource::Lerp {
            lerp: (a.to_string(), b.to_string(), 0.5),
        }
    } else {
        JointSource::Joint(s.to_string())
    }
}

/// A map resolved against one BVH: joint indices.
#[derive(Clone, Debug)]
pub struct ResolvedMap {
    terms: Vec<(usize, usize, f64)>,
}

impl ResolvedMap {
    /// The 18 joints from the BVH joints' world positions.
    pub fn eval(&self, world: &[DVec3]) -> JointPositions {
        let mut out = JointPositions::default();
        for (j, (a, b, t)) in self.terms.iter().enumerate() {
            out.0[j] = world[*a].lerp(world[*b], *t);
        }
        out
    }
}

/// Finds a BVH joint: exact, else ignoring case and a `namespace:` prefix.
/// `a|b` tries `a` then `b`.
fn find(b: &Bvh, name: &str) -> Option<usize> {
    for alt in name.split('|') {
        if let Some(i) = b.joint_index(alt) {
            return Some(i);
        }
        let want = alt.to_ascii_lowercase();
        let found = b.joints.iter().position(|j| {
            let n = j
                .name
                .rsplit(':')
                .next()
                .unwrap_or(&j.name)
                .to_ascii_lowercase();
            n == want
        });
        if found.is_some() {
            return found;
        }
        // "X/end" where X's end site is nested under a namespaced name.
        if let Some(base) = alt.strip_suffix("/end")
            && let Some(p) = find(b, base)
            && let Some(e) = b
                .joints
                .iter()
                .position(|j| j.is_end_site && j.parent == Some(p))
        {
            return Some(e);
        }
    }
    None
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    name: Option<String>,
    joints: BTreeMap<String, JointSource>,
}

impl JointMap {
    pub fn builtin(name: &str) -> Option<JointMap> {
        BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, table)| JointMap {
                name: n.to_string(),
                sources: table.iter().map(|(_, s)| parse_source(s)).collect(),
            })
    }

    /// The first built-in map that resolves against `b`.
    pub fn detect(b: &Bvh) -> Option<JointMap> {
        BUILTIN
            .iter()
            .filter_map(|(n, _)| JointMap::builtin(n))
            .find(|m| m.resolve(b).is_ok())
    }

    /// Reads a TOML map file (see the module docs).
    pub fn from_toml(path: &std::path::Path) -> Result<JointMap, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let raw: MapFile = voxcap_core::diag::from_toml(path, &text).map_err(|e| e.to_string())?;
        let mut sources = Vec::new();
        for j in Joint::ALL {
            let s = raw
                .joints
                .get(j.name())
                .ok_or_else(|| format!("{}: joints.{}: missing", path.display(), j.name()))?;
            sources.push(s.clone());
        }
        if let Some(k) = raw.joints.keys().find(|k| Joint::from_name(k).is_none()) {
            let hint = voxcap_core::diag::did_you_mean(k, Joint::NAMES)
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(format!(
                "{}: joints.{k}: not one of the 18 joints{hint}",
                path.display()
            ));
        }
        Ok(JointMap {
            name: raw.name.unwrap_or_else(|| path.display().to_string()),
            sources,
        })
    }

    pub fn resolve(&self, b: &Bvh) -> Result<ResolvedMap, String> {
        let need = |n: &str| {
            find(b, n)
                .ok_or_else(|| format!("joint map \"{}\": no BVH joint named \"{n}\"", self.name))
        };
        let mut terms = Vec::with_capacity(JOINT_COUNT);
        for s in &self.sources {
            terms.push(match s {
                JointSource::Joint(n) => {
                    let i = need(n)?;
                    (i, i, 0.0)
                }
                JointSource::Mid { mid: [a, c] } => (need(a)?, need(c)?, 0.5),
                JointSource::Lerp { lerp: (a, c, t) } => {
                    if !t.is_finite() {
                        return Err(format!("joint map \"{}\": lerp weight {t}", self.name));
                    }
                    (need(a)?, need(c)?, *t)
                }
            });
        }
        Ok(ResolvedMap { terms })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_tables_are_in_joint_order() {
        for (name, table) in BUILTIN {
            for (i, (j, _)) in table.iter().enumerate() {
                assert_eq!(*j, Joint::NAMES[i], "map {name}");
            }
        }
    }
}
