//! PLY point clouds (binary little-endian, float x y z in mm), as MeshLab,
//! Open3D and CloudCompare open them.

use glam::Vec3;
use std::io::Write;
use std::path::Path;

/// Writes points as a binary PLY file.
pub fn write_ply(path: &Path, points: &[Vec3], comment: &str) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\ncomment {}\ncomment units: millimetres, world frame, Z up\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        comment.replace('\n', " "),
        points.len()
    )?;
    for p in points {
        f.write_all(&p.x.to_le_bytes())?;
        f.write_all(&p.y.to_le_bytes())?;
        f.write_all(&p.z.to_le_bytes())?;
    }
    f.flush()
}

/// Reads back a file written by [`write_ply`] (for tests).
pub fn read_ply(path: &Path) -> Result<Vec<Vec3>, String> {
    let data = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let end = data
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or("no end_header")?
        + 11;
    let header = std::str::from_utf8(&data[..end]).map_err(|_| "header is not text")?;
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .ok_or("no vertex count")?
        .trim()
        .parse()
        .map_err(|_| "bad vertex count")?;
    let body = &data[end..];
    if body.len() != n * 12 {
        return Err(format!(
            "{} bytes of vertices, expected {}",
            body.len(),
            n * 12
        ));
    }
    Ok(body
        .chunks_exact(12)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes(c[k..k + 4].try_into().expect("4 bytes"));
            Vec3::new(f(0), f(4), f(8))
        })
        .collect())
}
