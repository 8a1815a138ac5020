//! Motions for the simulated room: humanoid BVH files (any naming, through a
//! joint map) and built-in procedural motions, turned into the paper's
//! 18-joint skeleton in mm, world frame (Z up), at the rig's rate.
//!
//! The skeleton is the paper's: bone lengths are fixed. A BVH is retargeted
//! onto it (root position and bone directions from the file, lengths the
//! per-bone median), which moves no joint of a rigid BVH segment at all.

pub mod builtin;
pub mod bvh;
pub mod map;
pub mod timeline;

use bvh::Bvh;
use glam::{DQuat, DVec3};
use map::JointMap;
use std::path::Path;
use voxcap_core::skeleton::{BoneDirections, BoneLengths, Joint, JointPositions};

/// A motion sampled at a fixed rate.
#[derive(Clone, Debug)]
pub struct Motion {
    pub name: String,
    pub rate_hz: f64,
    pub lengths: BoneLengths,
    pub frames: Vec<JointPositions>,
}

/// Units a BVH file may be in, with their length in mm.
pub const BVH_UNITS: [(&str, f64); 5] = [
    ("mm", 1.0),
    ("cm", 10.0),
    ("m", 1000.0),
    ("inch", 25.4),
    // The cgspeed conversion of the CMU database: 1 unit = 0.056444 m.
    ("cmu", 56.444),
];

/// How to read a BVH.
#[derive(Clone, Debug, Default)]
pub struct BvhOptions {
    /// Length of one file unit in mm; `None` guesses from the leg length.
    pub unit_mm: Option<f64>,
    /// A joint map; `None` picks the first built-in map whose names all exist.
    pub map: Option<JointMap>,
    /// The file is Z-up already (most are Y-up).
    pub z_up: bool,
}

/// What the BVH import found (for logs and tests).
#[derive(Clone, Debug)]
pub struct BvhImport {
    pub motion: Motion,
    pub map_name: String,
    pub unit_mm: f64,
    /// The 18 joints straight from the file's FK (before retargeting to fixed lengths).
    pub raw: Vec<JointPositions>,
    /// Largest distance between a raw and a retargeted joint, mm.
    pub retarget_max_mm: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    #[error(transparent)]
    Bvh(#[from] bvh::BvhError),
    #[error("{file}: {message}")]
    Map { file: String, message: String },
    #[error("unknown built-in motion \"{name}\" (expected one of: {})", builtin::NAMES.join(", "))]
    UnknownBuiltin { name: String },
}

/// Guesses the unit from the leg (hip → knee → ankle) length in file units,
/// picking the unit that makes it closest to 800 mm on a log scale.
pub fn guess_unit_mm(leg_length_file_units: f64) -> f64 {
    BVH_UNITS
        .iter()
        .map(|(_, mm)| (((leg_length_file_units * mm) / 800.0).ln().abs(), *mm))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, mm)| mm)
        .unwrap_or(1.0)
}

/// Reads a humanoid BVH into the 18-joint skeleton at `rate_hz`.
pub fn load_bvh(path: &Path, rate_hz: f64, opts: &BvhOptions) -> Result<BvhImport, MotionError> {
    let file = path.display().to_string();
    let b = Bvh::load(path)?;
    import_bvh(&b, &file, rate_hz, opts)
}

pub fn import_bvh(
    b: &Bvh,
    file: &str,
    rate_hz: f64,
    opts: &BvhOptions,
) -> Result<BvhImport, MotionError> {
    if b.frame_count == 0 {
        return Err(MotionError::Map {
            file: file.into(),
            message: "the file has no frames".into(),
        });
    }
    let map = match &opts.map {
        Some(m) => m.clone(),
        None => JointMap::detect(b).ok_or_else(|| MotionError::Map {
            file: file.into(),
            message: format!(
                "no built-in joint map fits this skeleton (tried {}); give a map file",
                map::BUILTIN
                    .iter()
                    .map(|m| m.0)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?,
    };
    let resolved = map.resolve(b).map_err(|message| MotionError::Map {
        file: file.into(),
        message,
    })?;
    // Rest pose (all channels zero) for the leg length.
    let rest_local: Vec<(DQuat, DVec3)> = b
        .joints
        .iter()
        .map(|j| (DQuat::IDENTITY, j.offset))
        .collect();
    let rest = resolved.eval(&b.forward_kinematics(&rest_local));
    let leg = (rest.get(Joint::LHip) - rest.get(Joint::LKnee)).length()
        + (rest.get(Joint::LKnee) - rest.get(Joint::LAnkle)).length();
    if !(leg > 0.0) {
        return Err(MotionError::Map {
            file: file.into(),
            message: "the leg (hip → knee → ankle) has zero length in the rest pose".into(),
        });
    }
    let unit = opts.unit_mm.unwrap_or_else(|| guess_unit_mm(leg));
    let axes = if opts.z_up {
        glam::DMat3::IDENTITY
    } else {
        Bvh::z_up_from_y_up()
    };

    let duration = (b.frame_count - 1) as f64 * b.frame_time_s;
    let n_out = (duration * rate_hz + 1e-3).floor() as usize + 1;
    let locals: Vec<Vec<(DQuat, DVec3)>> = (0..b.frame_count).map(|f| b.local_pose(f)).collect();
    let mut raw = Vec::with_capacity(n_out);
    for k in 0..n_out {
        let f = (k as f64 / rate_hz) / b.frame_time_s;
        let f0 = (f.floor() as usize).min(b.frame_count - 1);
        let f1 = (f0 + 1).min(b.frame_count - 1);
        let w = (f - f0 as f64).clamp(0.0, 1.0);
        let local: Vec<(DQuat, DVec3)> = locals[f0]
            .iter()
            .zip(&locals[f1])
            .map(|((q0, t0), (q1, t1))| (q0.slerp(*q1, w), t0.lerp(*t1, w)))
            .collect();
        let world: Vec<DVec3> = b
            .forward_kinematics(&local)
            .into_iter()
            .map(|p| axes * p * unit)
            .collect();
        raw.push(resolved.eval(&world));
    }
    let lengths = BoneLengths::median_of(&raw);
    let mut retarget_max_mm = 0.0f64;
    let frames: Vec<JointPositions> = raw
        .iter()
        .map(|p| {
            let rigid = BoneDirections::from_positions(p).to_positions(&lengths);
            for j in Joint::ALL {
                retarget_max_mm = retarget_max_mm.max((rigid.get(j) - p.get(j)).length());
            }
            rigid
        })
        .collect();
    let name = Path::new(file)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| file.to_string());
    Ok(BvhImport {
        motion: Motion {
            name,
            rate_hz,
            lengths,
            frames,
        },
        map_name: map.name.clone(),
        unit_mm: unit,
        raw,
        retarget_max_mm,
    })
}

/// Loads a motion named on the command line: `builtin:NAME` or a BVH path.
pub fn load(spec: &str, rate_hz: f64, seconds: f64) -> Result<Motion, MotionError> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        builtin::generate(name, rate_hz, seconds).ok_or_else(|| MotionError::UnknownBuiltin {
            name: name.to_string(),
        })
    } else {
        Ok(load_bvh(Path::new(spec), rate_hz, &BvhOptions::default())?.motion)
    }
}
