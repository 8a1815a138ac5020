//! BVH (Biovision hierarchy) writer.
//!
//! The hierarchy is [`super::kinematics::Hierarchy`] built from the measured bone
//! lengths, in BVH's usual axes: Y up, the rest pose facing +Z, so
//! `(x, y, z)_bvh = (x, z, −y)_world`; millimetres. The root has six channels
//! (`Xposition Yposition Zposition Zrotation Xrotation Yrotation`), every
//! other node three; the rotation of a node is `Rz · Rx · Ry` (degrees)
//! relative to its parent, and a joint's position is
//! `parent position + parent rotation · OFFSET`. Forward kinematics of the
//! file reproduces the tracked joints to float precision.

use super::kinematics::Hierarchy;
use super::{FrameWriter, Header};
use glam::{DQuat, DVec3, EulerRot};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use voxcap_core::skeleton::{Joint, JointPositions};

/// World (Z up) → BVH (Y up): a −90° turn about X.
fn to_bvh() -> DQuat {
    DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2)
}

pub struct BvhWriter {
    out: BufWriter<std::fs::File>,
    hierarchy: Hierarchy,
    frames_at: u64,
    frames: u64,
    last: Option<String>,
}

impl BvhWriter {
    pub fn new(file: std::fs::File, header: &Header) -> std::io::Result<Self> {
        let hierarchy = Hierarchy::new(header.lengths);
        let mut text = String::from("HIERARCHY\n");
        write_node(&hierarchy, 0, 0, &mut text);
        text.push_str("MOTION\n");
        let frames_at = (text.len() + "Frames: ".len()) as u64;
        text.push_str(&format!("Frames: {:<12}\n", 0));
        text.push_str(&format!("Frame Time: {:.8}\n", 1.0 / header.rate_hz));
        let mut out = BufWriter::new(file);
        out.write_all(text.as_bytes())?;
        Ok(Self {
            out,
            hierarchy,
            frames_at,
            frames: 0,
            last: None,
        })
    }

    /// One motion line: the root position and every node's rotation.
    pub fn motion_line(hierarchy: &Hierarchy, joints: &JointPositions) -> String {
        let m = to_bvh();
        let root = m * joints.get(Joint::Root);
        let mut line = format!("{:.6} {:.6} {:.6}", root.x, root.y, root.z);
        for q in hierarchy.local_rotations(joints) {
            let qb = m * q * m.inverse();
            let (z, x, y) = qb.to_euler(EulerRot::ZXY);
            for a in [z, x, y] {
                line.push_str(&format!(" {:.6}", a.to_degrees()));
            }
        }
        line.push('\n');
        line
    }
}

fn write_node(h: &Hierarchy, i: usize, depth: usize, s: &mut String) {
    let n = &h.nodes[i];
    let pad = "  ".repeat(depth);
    let m = to_bvh();
    let off = m * n.offset_mm;
    if n.parent.is_none() {
        s.push_str(&format!("{pad}ROOT {}\n", n.name));
    } else {
        s.push_str(&format!("{pad}JOINT {}\n", n.name));
    }
    s.push_str(&format!("{pad}{{\n"));
    s.push_str(&format!("{pad}  OFFSET {}\n", fmt_v(off)));
    if n.parent.is_none() {
        s.push_str(&format!(
            "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        ));
    } else {
        s.push_str(&format!(
            "{pad}  CHANNELS 3 Zrotation Xrotation Yrotation\n"
        ));
    }
    for (k, c) in h.nodes.iter().enumerate() {
        if c.parent == Some(i) {
            write_node(h, k, depth + 1, s);
        }
    }
    if let Some(e) = n.end_mm {
        s.push_str(&format!(
            "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {}\n{pad}  }}\n",
            fmt_v(m * e)
        ));
    }
    s.push_str(&format!("{pad}}}\n"));
}

fn fmt_v(v: DVec3) -> String {
    // Clean zeros: -0.000000 reads oddly.
    let c = |x: f64| if x.abs() < 5e-7 { 0.0 } else { x };
    format!("{:.6} {:.6} {:.6}", c(v.x), c(v.y), c(v.z))
}

impl FrameWriter for BvhWriter {
    fn frame(&mut self, joints: Option<&JointPositions>) -> std::io::Result<()> {
        let line = match joints {
            Some(j) => Self::motion_line(&self.hierarchy, j),
            None => self
                .last
                .clone()
                .ok_or_else(|| std::io::Error::other("a gap before the first pose"))?,
        };
        self.out.write_all(line.as_bytes())?;
        self.last = Some(line);
        self.frames += 1;
        Ok(())
    }

    fn finish(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        let f = self.out.get_mut();
        f.seek(SeekFrom::Start(self.frames_at))?;
        f.write_all(format!("{:<12}", self.frames).as_bytes())?;
        f.seek(SeekFrom::End(0))?;
        f.sync_data()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn euler_order_is_z_then_x_then_y() {
        let q = DQuat::from_euler(EulerRot::XYZ, 0.3, -0.7, 1.1);
        let (z, x, y) = q.to_euler(EulerRot::ZXY);
        let r = DMat3::from_rotation_z(z) * DMat3::from_rotation_x(x) * DMat3::from_rotation_y(y);
        let d = r - DMat3::from_quat(q);
        assert!(d.to_cols_array().iter().all(|v| v.abs() < 1e-12), "{d:?}");
    }

    #[test]
    fn axes_are_y_up() {
        assert!((to_bvh() * DVec3::Z - DVec3::Y).length() < 1e-12);
        assert!((to_bvh() * DVec3::NEG_Y - DVec3::Z).length() < 1e-12);
    }
}
