//! Rigs: a set of calibrated cameras and their common frame rate, read from
//! voxcap's own rig file (TOML, documented in `docs/config.md`) or imported
//! from another tool's calibration, and written back.
//!
//! A rig file:
//!
//! ```toml
//! name = "paper16"
//! rate_hz = 30.0
//!
//! [[camera]]
//! id = "cam00"
//! size = [648, 490]          # width, height in pixels
//! fx = 520.0                 # focal lengths and principal point, pixels
//! fy = 520.0
//! cx = 323.5
//! cy = 244.5
//! distortion = [0.0, 0.0, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3
//! [camera.camera_from_world]               # x_cam = R x_world + t
//! rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]   # or rodrigues = [rx, ry, rz]
//! translation_mm = [0.0, 0.0, 0.0]
//! ```

use crate::diag::{ConfigError, exact, from_toml};
use crate::geometry::{
    Camera, Distortion, Intrinsics, Isometry3, rodrigues_from_rotation, rotation_defect,
    rotation_from_rodrigues,
};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// A calibrated multi-camera rig.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    pub name: String,
    pub rate_hz: f64,
    pub cameras: Vec<Camera>,
}

/// The on-disk form of a rig (TOML rig files and session manifests).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    /// A name for the rig, shown in summaries.
    #[serde(default)]
    pub name: Option<String>,
    /// Trigger rate of the cameras, Hz.
    pub rate_hz: f64,
    /// The cameras, in the order their frames are indexed.
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraEntry>,
}

/// One camera of a rig file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    /// Unique camera id (used by acquisition settings and in sessions).
    pub id: String,
    /// Image size `[width, height]`, pixels.
    #[serde(deserialize_with = "exact::array")]
    pub size: [u32; 2],
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (top-left pixel centre is 0).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew `K[0][1]` (normally 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub skew: f64,
    /// OpenCV distortion `[k1, k2, p1, p2, k3]`.
    #[serde(default, deserialize_with = "exact::array")]
    pub distortion: [f64; 5],
    /// Extrinsics.
    pub camera_from_world: PoseEntry,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// Extrinsics `x_cam = R x_world + t` (OpenCV's rvec/tvec convention), mm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseEntry {
    /// Rotation matrix rows. Give this or `rodrigues`.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "exact::matrix_opt"
    )]
    pub rotation: Option<[[f64; 3]; 3]>,
    /// Rodrigues vector (axis × angle in radians). Give this or `rotation`.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "exact::array_opt"
    )]
    pub rodrigues: Option<[f64; 3]>,
    /// Translation, mm.
    #[serde(deserialize_with = "exact::array")]
    pub translation_mm: [f64; 3],
}

impl CameraEntry {
    pub fn from_camera(c: &Camera) -> Self {
        let r = c.camera_from_world.rotation;
        let rows = [
            r.row(0).to_array(),
            r.row(1).to_array(),
            r.row(2).to_array(),
        ];
        let i = &c.intrinsics;
        Self {
            id: c.id.clone(),
            size: [i.width, i.height],
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            skew: i.skew,
            distortion: i.distortion.to_array(),
            camera_from_world: PoseEntry {
                rotation: Some(rows),
                rodrigues: None,
                translation_mm: c.camera_from_world.translation.to_array(),
            },
        }
    }

    /// Validates into a camera; errors name `key_prefix.field`.
    pub fn to_camera(&self, file: &Path, key_prefix: &str) -> Result<Camera, ConfigError> {
        let bad =
            |field: &str, msg: String| ConfigError::new(file, format!("{key_prefix}.{field}"), msg);
        if self.id.trim().is_empty() {
            return Err(bad("id", "camera id must not be empty".into()));
        }
        let [w, h] = self.size;
        if w == 0 || h == 0 || w > 65535 || h > 65535 {
            return Err(bad(
                "size",
                format!("= [{w}, {h}]: expected [width, height] between 1 and 65535"),
            ));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    name,
                    format!("= {v}: expected a positive focal length in pixels"),
                ));
            }
        }
        for (name, v) in [("cx", self.cx), ("cy", self.cy), ("skew", self.skew)] {
            if !v.is_finite() {
                return Err(bad(
                    name,
                    format!("= {v}: expected a finite number of pixels"),
                ));
            }
        }
        if let Some(i) = self.distortion.iter().position(|v| !v.is_finite()) {
            return Err(bad("distortion", format!("coefficient {i} is not finite")));
        }
        let pose = &self.camera_from_world;
        let rotation = match (pose.rotation, pose.rodrigues) {
            (Some(rows), None) => {
                let m = DMat3::from_cols_array_2d(&rows).transpose();
                let defect = rotation_defect(m);
                if !(defect < 1e-6) {
                    return Err(bad(
                        "camera_from_world.rotation",
                        format!(
                            "is not a rotation matrix (|RᵀR − I| or |det − 1| = {defect:.3e}, expected < 1e-6)"
                        ),
                    ));
                }
                m
            }
            (None, Some(r)) => {
                let v = DVec3::from_array(r);
                if !v.is_finite() {
                    return Err(bad("camera_from_world.rodrigues", "must be finite".into()));
                }
                rotation_from_rodrigues(v)
            }
            (Some(_), Some(_)) => {
                return Err(bad(
                    "camera_from_world",
                    "give either `rotation` or `rodrigues`, not both".into(),
                ));
            }
            (None, None) => {
                return Err(bad(
                    "camera_from_world",
                    "missing `rotation` (3×3 rows) or `rodrigues`".into(),
                ));
            }
        };
        let t = DVec3::from_array(pose.translation_mm);
        if !t.is_finite() {
            return Err(bad(
                "camera_from_world.translation_mm",
                "must be finite".into(),
            ));
        }
        let intr = Intrinsics {
            width: w,
            height: h,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            skew: self.skew,
            distortion: Distortion::from_array(self.distortion),
        };
        Ok(Camera::new(
            self.id.clone(),
            intr,
            Isometry3::new(rotation, t),
        ))
    }
}

impl RigFile {
    pub fn from_rig(rig: &Rig) -> Self {
        Self {
            name: Some(rig.name.clone()),
            rate_hz: rig.rate_hz,
            cameras: rig.cameras.iter().map(CameraEntry::from_camera).collect(),
        }
    }

    /// Validates into a rig. `key_root` prefixes key paths (e.g. `rig` inside a manifest).
    pub fn to_rig(&self, file: &Path, key_root: &str) -> Result<Rig, ConfigError> {
        let prefix = |k: &str| {
            if key_root.is_empty() {
                k.to_string()
            } else {
                format!("{key_root}.{k}")
            }
        };
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 10_000.0) {
            return Err(ConfigError::new(
                file,
                prefix("rate_hz"),
                format!(
                    "= {}: expected a frame rate in Hz between 0 and 10000",
                    self.rate_hz
                ),
            ));
        }
        if self.cameras.is_empty() {
            return Err(ConfigError::new(
                file,
                prefix("camera"),
                "a rig needs at least one camera",
            ));
        }
        if self.cameras.len() > 64 {
            return Err(ConfigError::new(
                file,
                prefix("camera"),
                format!("{} cameras: at most 64 are supported", self.cameras.len()),
            ));
        }
        let mut cameras = Vec::with_capacity(self.cameras.len());
        for (i, c) in self.cameras.iter().enumerate() {
            let key = prefix(&format!("camera[{i}]"));
            if let Some(j) = self.cameras[..i].iter().position(|o| o.id == c.id) {
                return Err(ConfigError::new(
                    file,
                    format!("{key}.id"),
                    format!("= \"{}\": duplicate of camera[{j}]", c.id),
                ));
            }
            cameras.push(c.to_camera(file, &key)?);
        }
        Ok(Rig {
            name: self.name.clone().unwrap_or_else(|| {
                file.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            }),
            rate_hz: self.rate_hz,
            cameras,
        })
    }
}

impl Rig {
    /// Reads a voxcap rig file.
    pub fn load(path: &Path) -> Result<Rig, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::new(path, "", format!("cannot read rig file: {e}")))?;
        let raw: RigFile = from_toml(path, &text)?;
        raw.to_rig(path, "")
    }

    pub fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.id == id)
    }

    /// The rig as a commented TOML rig file.
    pub fn to_toml(&self, comment: &str) -> String {
        let mut s = String::new();
        for line in comment.lines() {
            let _ = writeln!(s, "# {line}");
        }
        let _ = writeln!(s, "name = {:?}", self.name);
        let _ = writeln!(s, "rate_hz = {}", fmt_f(self.rate_hz));
        for c in &self.cameras {
            let i = &c.intrinsics;
            let centre = c.centre_in_world();
            let _ = writeln!(s);
            let _ = writeln!(
                s,
                "# optical centre in world: [{:.1}, {:.1}, {:.1}] mm",
                centre.x, centre.y, centre.z
            );
            let _ = writeln!(s, "[[camera]]");
            let _ = writeln!(s, "id = {:?}", c.id);
            let _ = writeln!(s, "size = [{}, {}]", i.width, i.height);
            let _ = writeln!(s, "fx = {}", fmt_f(i.fx));
            let _ = writeln!(s, "fy = {}", fmt_f(i.fy));
            let _ = writeln!(s, "cx = {}", fmt_f(i.cx));
            let _ = writeln!(s, "cy = {}", fmt_f(i.cy));
            if i.skew != 0.0 {
                let _ = writeln!(s, "skew = {}", fmt_f(i.skew));
            }
            let d = i.distortion.to_array().map(fmt_f);
            let _ = writeln!(s, "distortion = [{}]", d.join(", "));
            let _ = writeln!(s, "[camera.camera_from_world]");
            let r = c.camera_from_world.rotation;
            let rows: Vec<String> = (0..3)
                .map(|k| {
                    let row = r.row(k).to_array().map(fmt_f);
                    format!("[{}]", row.join(", "))
                })
                .collect();
            let _ = writeln!(s, "rotation = [{}]", rows.join(", "));
            let t = c.camera_from_world.translation.to_array().map(fmt_f);
            let _ = writeln!(s, "translation_mm = [{}]", t.join(", "));
            let rv = rodrigues_from_rotation(r);
            let _ = writeln!(s, "# rodrigues = [{:.9}, {:.9}, {:.9}]", rv.x, rv.y, rv.z);
        }
        s
    }
}

/// Shortest float text that reads back to the same f64, always with a '.'.
fn fmt_f(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn sample() -> Rig {
        let intr = Intrinsics {
            width: 648,
            height: 490,
            fx: 512.25,
            fy: 512.25,
            cx: 323.5,
            cy: 244.5,
            skew: 0.0,
            distortion: Distortion::from_array([-0.1, 0.01, 0.0, 0.0, 0.0]),
        };
        let cams = (0..3)
            .map(|i| {
                let a = i as f64 * 2.0;
                Camera::look_at(
                    format!("cam{i:02}"),
                    intr,
                    DVec3::new(3500.0 * a.cos(), 3500.0 * a.sin(), 2800.0),
                    DVec3::new(0.0, 0.0, 1100.0),
                )
            })
            .collect();
        Rig {
            name: "t".into(),
            rate_hz: 30.0,
            cameras: cams,
        }
    }

    #[test]
    fn toml_round_trip_is_exact() {
        let rig = sample();
        let text = rig.to_toml("test rig");
        let raw: RigFile = from_toml(Path::new("t.toml"), &text).unwrap();
        let back = raw.to_rig(Path::new("t.toml"), "").unwrap();
        assert_eq!(back, rig);
    }

    #[test]
    fn bad_rotation_is_named() {
        let text = sample()
            .to_toml("")
            .replacen("rotation = [[", "rotation = [[2.0, ", 1);
        // Now the first row has 4 entries: a type error at that key.
        let e = from_toml::<RigFile>(Path::new("t.toml"), &text).unwrap_err();
        assert!(
            e.key.starts_with("camera[0].camera_from_world.rotation"),
            "{e}"
        );
    }

    #[test]
    fn non_orthonormal_rotation_is_rejected() {
        let mut raw = RigFile::from_rig(&sample());
        raw.cameras[1].camera_from_world.rotation =
            Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.1]]);
        let e = raw.to_rig(Path::new("r.toml"), "").unwrap_err();
        assert_eq!(e.key, "camera[1].camera_from_world.rotation");
    }

    #[test]
    fn duplicate_ids_are_rejected() {
        let mut raw = RigFile::from_rig(&sample());
        raw.cameras[2].id = raw.cameras[0].id.clone();
        let e = raw.to_rig(Path::new("r.toml"), "").unwrap_err();
        assert_eq!(e.key, "camera[2].id");
        assert!(e.message.contains("duplicate"));
    }
}
