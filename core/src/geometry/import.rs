//! Importers for calibration files written by other tools. Each returns
//! cameras in voxcap's conventions (mm, `camera_from_world`, OpenCV lens model).
//!
//! | format | files | extrinsics | units |
//! |---|---|---|---|
//! | `easymocap` | `intri.yml` + `extri.yml` (OpenCV FileStorage) | `R_x` Rodrigues or `Rot_x` 3×3, `T_x`: camera_from_world | metres |
//! | `anipose` | `calibration.toml` | `rotation` Rodrigues, `translation`: camera_from_world | the board's unit (mm by default) |
//! | `caliscope` | `camera_array.toml` | `rotation` 3×3, `translation`: camera_from_world | metres |
//! | `voxelpose` | Shelf/Campus `calibration_*.json` | `R`, `T` = camera centre in world: `x_cam = R (X − T)` | mm |

use super::opencv_yaml::{self, Node};
use super::{
    Camera, Distortion, Intrinsics, Isometry3, nearest_rotation, rotation_defect,
    rotation_from_rodrigues,
};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The calibration file formats voxcap reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CalibrationFormat {
    /// EasyMocap-style OpenCV FileStorage pair `intri.yml` + `extri.yml`.
    Easymocap,
    /// Anipose / aniposelib `calibration.toml`.
    Anipose,
    /// Caliscope `camera_array.toml`.
    Caliscope,
    /// VoxelPose's Shelf/Campus JSON.
    Voxelpose,
}

impl CalibrationFormat {
    pub const ALL: [&'static str; 4] = ["easymocap", "anipose", "caliscope", "voxelpose"];

    /// The unit of lengths in the format's files, in mm, when the file does not say.
    pub fn default_unit_mm(self) -> f64 {
        match self {
            CalibrationFormat::Easymocap | CalibrationFormat::Caliscope => 1000.0,
            CalibrationFormat::Anipose | CalibrationFormat::Voxelpose => 1.0,
        }
    }
}

/// Options for an import.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// Length of one file unit in mm (1000 for metres). `None`: the format's default.
    pub unit_mm: Option<f64>,
    /// Image size for formats that do not store it (EasyMocap, VoxelPose).
    pub image_size: Option<(u32, u32)>,
}

/// An import error, naming the file and the place in it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {location}: {message}", file.display())]
pub struct CalibError {
    pub file: PathBuf,
    /// A key path (`cam_0.matrix`) or a line (`line 12`).
    pub location: String,
    pub message: String,
}

fn cerr(file: &Path, location: impl Into<String>, message: impl Into<String>) -> CalibError {
    CalibError {
        file: file.to_path_buf(),
        location: location.into(),
        message: message.into(),
    }
}

fn read_text(path: &Path) -> Result<String, CalibError> {
    std::fs::read_to_string(path).map_err(|e| cerr(path, "file", format!("cannot read: {e}")))
}

/// Reads a calibration file (or, for EasyMocap, its directory or `intri.yml`).
pub fn import(
    format: CalibrationFormat,
    path: &Path,
    opts: &ImportOptions,
) -> Result<Vec<Camera>, CalibError> {
    let unit = opts.unit_mm.unwrap_or(format.default_unit_mm());
    if !(unit.is_finite() && unit > 0.0) {
        return Err(cerr(
            path,
            "units",
            format!("unit must be a positive length in mm, got {unit}"),
        ));
    }
    let cams = match format {
        CalibrationFormat::Easymocap => import_easymocap(path, unit, opts.image_size)?,
        CalibrationFormat::Anipose => import_anipose(path, unit)?,
        CalibrationFormat::Caliscope => import_caliscope(path, unit)?,
        CalibrationFormat::Voxelpose => import_voxelpose(path, unit, opts.image_size)?,
    };
    if cams.is_empty() {
        return Err(cerr(path, "file", "no cameras found"));
    }
    Ok(cams)
}

fn check_intrinsics(file: &Path, at: &str, k: &[f64], size: (u32, u32)) -> Result<(), CalibError> {
    if k.len() != 9 {
        return Err(cerr(
            file,
            at,
            format!("camera matrix must be 3x3, found {} values", k.len()),
        ));
    }
    if !(k[0] > 0.0 && k[4] > 0.0 && k.iter().all(|v| v.is_finite())) {
        return Err(cerr(file, at, "camera matrix needs positive finite fx, fy"));
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
        return Err(cerr(
            file,
            at,
            "camera matrix is not of the form [[fx s cx] [0 fy cy] [0 0 1]]",
        ));
    }
    if size.0 == 0 || size.1 == 0 {
        return Err(cerr(
            file,
            at,
            format!("image size {}x{} is empty", size.0, size.1),
        ));
    }
    Ok(())
}

fn make_camera(
    file: &Path,
    at: &str,
    id: String,
    k: &[f64],
    dist: &[f64],
    size: (u32, u32),
    rotation: DMat3,
    translation_mm: DVec3,
) -> Result<Camera, CalibError> {
    check_intrinsics(file, at, k, size)?;
    let mut d = [0.0; 5];
    match dist.len() {
        0 | 4 | 5 => d[..dist.len()].copy_from_slice(dist),
        n => {
            return Err(cerr(
                file,
                at,
                format!("distortion must have 4 or 5 coefficients (k1 k2 p1 p2 [k3]), found {n}"),
            ));
        }
    }
    if !d.iter().all(|v| v.is_finite()) {
        return Err(cerr(file, at, "distortion coefficients must be finite"));
    }
    let defect = rotation_defect(rotation);
    if !(defect < 1e-4) {
        return Err(cerr(
            file,
            at,
            format!("rotation is not orthonormal (defect {defect:.2e})"),
        ));
    }
    if !translation_mm.is_finite() {
        return Err(cerr(file, at, "translation must be finite"));
    }
    // Files store rotations to a few decimals; use the exact rotation nearest
    // to what they say (OpenCV does the same when it converts one).
    let rotation = nearest_rotation(rotation);
    let intr = Intrinsics {
        width: size.0,
        height: size.1,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        skew: k[1],
        distortion: Distortion::from_array(d),
    };
    Ok(Camera::new(
        id,
        intr,
        Isometry3::new(rotation, translation_mm),
    ))
}

fn mat3_rows(v: &[f64]) -> DMat3 {
    DMat3::from_cols_array(&[v[0], v[3], v[6], v[1], v[4], v[7], v[2], v[5], v[8]])
}

// ---------------------------------------------------------------- EasyMocap

fn import_easymocap(
    path: &Path,
    unit: f64,
    image_size: Option<(u32, u32)>,
) -> Result<Vec<Camera>, CalibError> {
    let (intri_path, extri_path) = if path.is_dir() {
        (path.join("intri.yml"), path.join("extri.yml"))
    } else {
        let dir = path.parent().unwrap_or(Path::new("."));
        (path.to_path_buf(), dir.join("extri.yml"))
    };
    let parse = |p: &Path| -> Result<Node, CalibError> {
        let text = read_text(p)?;
        opencv_yaml::parse(&text).map_err(|e| cerr(p, format!("line {}", e.line), e.message))
    };
    let intri = parse(&intri_path)?;
    let extri = parse(&extri_path)?;
    let names = match intri.get("names") {
        Some(Node::Seq { items, .. }) => items
            .iter()
            .map(|n| match n {
                Node::Scalar { text, .. } => Ok(text.clone()),
                other => Err(cerr(
                    &intri_path,
                    format!("line {}", other.line()),
                    "camera name is not a scalar",
                )),
            })
            .collect::<Result<Vec<_>, _>>()?,
        Some(other) => {
            return Err(cerr(
                &intri_path,
                format!("line {}", other.line()),
                "'names' is not a sequence",
            ));
        }
        None => {
            return Err(cerr(
                &intri_path,
                "names",
                "missing the 'names' list of cameras",
            ));
        }
    };
    let mut cams = Vec::new();
    for name in names {
        let mat = |file: &Path,
                   root: &Node,
                   key: &str|
         -> Result<Option<(usize, usize, Vec<f64>)>, CalibError> {
            match root.get(key) {
                None => Ok(None),
                Some(n) => n.as_matrix().map(Some).ok_or_else(|| {
                    cerr(file, format!("{key} (line {})", n.line()), "not a matrix")
                }),
            }
        };
        let (kr, kc, k) = mat(&intri_path, &intri, &format!("K_{name}"))?
            .ok_or_else(|| cerr(&intri_path, format!("K_{name}"), "missing camera matrix"))?;
        if (kr, kc) != (3, 3) {
            return Err(cerr(
                &intri_path,
                format!("K_{name}"),
                format!("expected 3x3, found {kr}x{kc}"),
            ));
        }
        let dist = mat(&intri_path, &intri, &format!("dist_{name}"))?
            .map(|(_, _, d)| d)
            .unwrap_or_default();
        let size = match (intri.get(&format!("W_{name}")), intri.get(&format!("H_{name}"))) {
            (Some(w), Some(h)) => match (w.as_f64(), h.as_f64()) {
                (Some(w), Some(h)) if w >= 1.0 && h >= 1.0 => (w as u32, h as u32),
                _ => return Err(cerr(&intri_path, format!("W_{name}/H_{name}"), "image size is not a positive number")),
            },
            _ => image_size.ok_or_else(|| {
                cerr(
                    &intri_path,
                    format!("K_{name}"),
                    "intri.yml does not store the image size: give image_size = [width, height] with the calibration",
                )
            })?,
        };
        let rotation = if let Some((r, c, rot)) = mat(&extri_path, &extri, &format!("Rot_{name}"))?
        {
            if (r, c) != (3, 3) {
                return Err(cerr(
                    &extri_path,
                    format!("Rot_{name}"),
                    format!("expected 3x3, found {r}x{c}"),
                ));
            }
            mat3_rows(&rot)
        } else if let Some((r, c, rv)) = mat(&extri_path, &extri, &format!("R_{name}"))? {
            if r * c != 3 {
                return Err(cerr(
                    &extri_path,
                    format!("R_{name}"),
                    format!("expected a 3x1 Rodrigues vector, found {r}x{c}"),
                ));
            }
            rotation_from_rodrigues(DVec3::new(rv[0], rv[1], rv[2]))
        } else {
            return Err(cerr(
                &extri_path,
                format!("R_{name}"),
                "missing rotation (R_ or Rot_)",
            ));
        };
        let (tr, tc, t) = mat(&extri_path, &extri, &format!("T_{name}"))?
            .ok_or_else(|| cerr(&extri_path, format!("T_{name}"), "missing translation"))?;
        if tr * tc != 3 {
            return Err(cerr(
                &extri_path,
                format!("T_{name}"),
                format!("expected 3x1, found {tr}x{tc}"),
            ));
        }
        cams.push(make_camera(
            &intri_path,
            &format!("K_{name}"),
            name.clone(),
            &k,
            &dist,
            size,
            rotation,
            DVec3::new(t[0], t[1], t[2]) * unit,
        )?);
    }
    Ok(cams)
}

// ---------------------------------------------------------------- TOML helpers

fn toml_table(path: &Path) -> Result<toml::Table, CalibError> {
    let text = read_text(path)?;
    text.parse::<toml::Table>().map_err(|e| {
        let loc = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}")
            })
            .unwrap_or_else(|| "file".into());
        cerr(path, loc, e.message().to_string())
    })
}

fn num(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn toml_numbers(file: &Path, at: &str, v: Option<&toml::Value>) -> Result<Vec<f64>, CalibError> {
    let v = v.ok_or_else(|| cerr(file, at, "missing"))?;
    let mut out = Vec::new();
    fn flatten(v: &toml::Value, out: &mut Vec<f64>) -> bool {
        match v {
            toml::Value::Array(a) => a.iter().all(|x| flatten(x, out)),
            other => match num(other) {
                Some(f) => {
                    out.push(f);
                    true
                }
                None => false,
            },
        }
    }
    if !flatten(v, &mut out) {
        return Err(cerr(file, at, "expected numbers"));
    }
    Ok(out)
}

fn toml_size(file: &Path, at: &str, v: Option<&toml::Value>) -> Result<(u32, u32), CalibError> {
    let s = toml_numbers(file, at, v)?;
    if s.len() != 2 || s.iter().any(|x| *x < 1.0 || x.fract() != 0.0 || *x > 1e6) {
        return Err(cerr(
            file,
            at,
            format!("expected [width, height] in pixels, found {s:?}"),
        ));
    }
    Ok((s[0] as u32, s[1] as u32))
}

// ---------------------------------------------------------------- Anipose

fn import_anipose(path: &Path, unit: f64) -> Result<Vec<Camera>, CalibError> {
    let table = toml_table(path)?;
    let mut keys: Vec<&String> = table.keys().filter(|k| k.starts_with("cam_")).collect();
    keys.sort_by_key(|k| k[4..].parse::<u64>().unwrap_or(u64::MAX));
    let mut cams = Vec::new();
    for key in keys {
        let t = table[key]
            .as_table()
            .ok_or_else(|| cerr(path, key.as_str(), "expected a table"))?;
        let name = t
            .get("name")
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .unwrap_or_else(|| key.clone());
        let size = toml_size(path, &format!("{key}.size"), t.get("size"))?;
        let k = toml_numbers(path, &format!("{key}.matrix"), t.get("matrix"))?;
        let dist = toml_numbers(path, &format!("{key}.distortions"), t.get("distortions"))?;
        let r = toml_numbers(path, &format!("{key}.rotation"), t.get("rotation"))?;
        if r.len() != 3 {
            return Err(cerr(
                path,
                format!("{key}.rotation"),
                "expected a Rodrigues vector of 3 numbers",
            ));
        }
        let tr = toml_numbers(path, &format!("{key}.translation"), t.get("translation"))?;
        if tr.len() != 3 {
            return Err(cerr(
                path,
                format!("{key}.translation"),
                "expected 3 numbers",
            ));
        }
        cams.push(make_camera(
            path,
            key,
            name,
            &k,
            &dist,
            size,
            rotation_from_rodrigues(DVec3::new(r[0], r[1], r[2])),
            DVec3::new(tr[0], tr[1], tr[2]) * unit,
        )?);
    }
    Ok(cams)
}

// ---------------------------------------------------------------- Caliscope

fn import_caliscope(path: &Path, unit: f64) -> Result<Vec<Camera>, CalibError> {
    let table = toml_table(path)?;
    let cameras = table
        .get("cameras")
        .and_then(|v| v.as_table())
        .ok_or_else(|| cerr(path, "cameras", "missing the [cameras.N] tables"))?;
    let mut keys: Vec<&String> = cameras.keys().collect();
    keys.sort_by_key(|k| k.parse::<u64>().unwrap_or(u64::MAX));
    let mut cams = Vec::new();
    for key in keys {
        let at = format!("cameras.{key}");
        let t = cameras[key]
            .as_table()
            .ok_or_else(|| cerr(path, &at, "expected a table"))?;
        if t.get("ignore").and_then(|v| v.as_bool()) == Some(true) {
            continue;
        }
        let size = toml_size(path, &format!("{at}.size"), t.get("size"))?;
        let k = toml_numbers(path, &format!("{at}.matrix"), t.get("matrix"))?;
        let dist = toml_numbers(path, &format!("{at}.distortions"), t.get("distortions"))?;
        let r = toml_numbers(path, &format!("{at}.rotation"), t.get("rotation"))?;
        let rotation = match r.len() {
            9 => mat3_rows(&r),
            3 => rotation_from_rodrigues(DVec3::new(r[0], r[1], r[2])),
            n => {
                return Err(cerr(
                    path,
                    format!("{at}.rotation"),
                    format!("expected 3x3 or 3 numbers, found {n}"),
                ));
            }
        };
        let tr = toml_numbers(path, &format!("{at}.translation"), t.get("translation"))?;
        if tr.len() != 3 {
            return Err(cerr(
                path,
                format!("{at}.translation"),
                "expected 3 numbers",
            ));
        }
        let id = match t.get("cam_id") {
            Some(v) => match v.as_integer() {
                Some(i) => format!("cam{i}"),
                None => return Err(cerr(path, format!("{at}.cam_id"), "expected an integer")),
            },
            None => format!("cam{key}"),
        };
        cams.push(make_camera(
            path,
            &at,
            id,
            &k,
            &dist,
            size,
            rotation,
            DVec3::new(tr[0], tr[1], tr[2]) * unit,
        )?);
    }
    Ok(cams)
}

// ---------------------------------------------------------------- VoxelPose JSON

fn import_voxelpose(
    path: &Path,
    unit: f64,
    image_size: Option<(u32, u32)>,
) -> Result<Vec<Camera>, CalibError> {
    let text = read_text(path)?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        cerr(
            path,
            format!("line {} column {}", e.line(), e.column()),
            e.to_string(),
        )
    })?;
    let obj = value
        .as_object()
        .ok_or_else(|| cerr(path, "file", "expected a JSON object of cameras"))?;
    let size = image_size.ok_or_else(|| {
        cerr(path, "file", "VoxelPose JSON does not store the image size: give image_size = [width, height] with the calibration")
    })?;
    let mut keys: Vec<&String> = obj.keys().collect();
    keys.sort_by_key(|k| k.parse::<u64>().unwrap_or(u64::MAX));
    let mut cams = Vec::new();
    for key in keys {
        let c = &obj[key];
        let flat = |field: &str| -> Result<Vec<f64>, CalibError> {
            let mut out = Vec::new();
            fn walk(v: &serde_json::Value, out: &mut Vec<f64>) -> bool {
                match v {
                    serde_json::Value::Array(a) => a.iter().all(|x| walk(x, out)),
                    serde_json::Value::Number(n) => {
                        out.push(n.as_f64().unwrap_or(f64::NAN));
                        true
                    }
                    _ => false,
                }
            }
            let v = c
                .get(field)
                .ok_or_else(|| cerr(path, format!("{key}.{field}"), "missing"))?;
            if !walk(v, &mut out) {
                return Err(cerr(path, format!("{key}.{field}"), "expected numbers"));
            }
            Ok(out)
        };
        let scalar = |field: &str| -> Result<f64, CalibError> {
            let v = flat(field)?;
            if v.len() != 1 {
                return Err(cerr(path, format!("{key}.{field}"), "expected one number"));
            }
            Ok(v[0])
        };
        let r = flat("R")?;
        if r.len() != 9 {
            return Err(cerr(path, format!("{key}.R"), "expected a 3x3 matrix"));
        }
        let t = flat("T")?;
        if t.len() != 3 {
            return Err(cerr(path, format!("{key}.T"), "expected 3 numbers"));
        }
        let kd = flat("k")?;
        let pd = flat("p")?;
        if kd.len() != 3 || pd.len() != 2 {
            return Err(cerr(
                path,
                format!("{key}.k"),
                "expected k = 3 radial and p = 2 tangential coefficients",
            ));
        }
        let (fx, fy, cx, cy) = (scalar("fx")?, scalar("fy")?, scalar("cx")?, scalar("cy")?);
        let rotation = mat3_rows(&r);
        let centre = DVec3::new(t[0], t[1], t[2]) * unit;
        let k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0];
        let dist = [kd[0], kd[1], pd[0], pd[1], kd[2]];
        cams.push(make_camera(
            path,
            key,
            key.clone(),
            &k,
            &dist,
            size,
            rotation,
            -(rotation * centre),
        )?);
    }
    Ok(cams)
}
