//! A BVH (Biovision hierarchy) reader: the hierarchy, channel layout and
//! frames, and forward kinematics giving every joint's (and end site's)
//! position in the file's frame and units. Errors name the line.

use glam::{DMat3, DQuat, DVec3};
use std::path::Path;

/// A rotation or position channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }
}

/// One joint (or end site, which has no channels and a name `<parent>/end`).
#[derive(Clone, Debug)]
pub struct BvhJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub offset: DVec3,
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel in a frame's values.
    pub channel_start: usize,
    pub is_end_site: bool,
}

/// A parsed BVH file.
#[derive(Clone, Debug)]
pub struct Bvh {
    pub joints: Vec<BvhJoint>,
    pub frame_time_s: f64,
    /// `frames × channel_count` values.
    pub values: Vec<f64>,
    pub channel_count: usize,
    pub frame_count: usize,
}

#[derive(Debug, thiserror::Error)]
#[error("{file}: line {line}: {message}")]
pub struct BvhError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

struct Tokens<'a> {
    toks: Vec<(usize, &'a str)>,
    pos: usize,
    file: String,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str, file: String) -> Self {
        let mut toks = Vec::new();
        for (i, line) in text.lines().enumerate() {
            for t in line.split_whitespace() {
                toks.push((i + 1, t));
            }
        }
        Self { toks, pos: 0, file }
    }

    fn line(&self) -> usize {
        self.toks
            .get(self.pos)
            .or(self.toks.last())
            .map(|t| t.0)
            .unwrap_or(1)
    }

    fn err(&self, message: impl Into<String>) -> BvhError {
        BvhError {
            file: self.file.clone(),
            line: self.line(),
            message: message.into(),
        }
    }

    fn next(&mut self) -> Result<&'a str, BvhError> {
        let t = self
            .toks
            .get(self.pos)
            .ok_or_else(|| self.err("unexpected end of file"))?
            .1;
        self.pos += 1;
        Ok(t)
    }

    fn peek(&self) -> Option<&'a str> {
        self.toks.get(self.pos).map(|t| t.1)
    }

    fn expect(&mut self, word: &str) -> Result<(), BvhError> {
        let t = self.next()?;
        if t.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            self.pos -= 1;
            Err(self.err(format!("expected '{word}', found '{t}'")))
        }
    }

    fn number(&mut self) -> Result<f64, BvhError> {
        let t = self.next()?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => {
                self.pos -= 1;
                Err(self.err(format!("expected a number, found '{t}'")))
            }
        }
    }
}

const MAX_JOINTS: usize = 1024;

impl Bvh {
    pub fn load(path: &Path) -> Result<Bvh, BvhError> {
        let text = std::fs::read_to_string(path).map_err(|e| BvhError {
            file: path.display().to_string(),
            line: 0,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, file: &str) -> Result<Bvh, BvhError> {
        let mut t = Tokens::new(text, file.to_string());
        t.expect("HIERARCHY")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut channel_count = 0usize;
        // Stack of open joints.
        let mut stack: Vec<usize> = Vec::new();
        let head = t.next()?;
        if !head.eq_ignore_ascii_case("ROOT") {
            t.pos -= 1;
            return Err(t.err(format!("expected 'ROOT', found '{head}'")));
        }
        let mut pending_name = Some(t.next()?.to_string());
        let mut pending_end = false;
        loop {
            if let Some(name) = pending_name.take() {
                t.expect("{")?;
                let parent = stack.last().copied();
                t.expect("OFFSET")?;
                let offset = DVec3::new(t.number()?, t.number()?, t.number()?);
                let mut channels = Vec::new();
                if !pending_end {
                    t.expect("CHANNELS")?;
                    let n = t.number()?;
                    if !(0.0..=6.0).contains(&n) || n.fract() != 0.0 {
                        return Err(t.err(format!("CHANNELS count {n}: expected 0 to 6")));
                    }
                    for _ in 0..n as usize {
                        let c = t.next()?;
                        let ch = Channel::parse(c).ok_or_else(|| {
                            t.pos -= 1;
                            t.err(format!("unknown channel '{c}'"))
                        })?;
                        if channels.contains(&ch) {
                            return Err(t.err(format!("channel '{c}' given twice")));
                        }
                        channels.push(ch);
                    }
                }
                if joints.len() >= MAX_JOINTS {
                    return Err(t.err(format!("more than {MAX_JOINTS} joints")));
                }
                let name = if pending_end {
                    format!(
                        "{}/end",
                        parent.map(|p| joints[p].name.as_str()).unwrap_or("")
                    )
                } else {
                    name
                };
                if !pending_end && joints.iter().any(|j| j.name == name) {
                    return Err(t.err(format!("joint name '{name}' used twice")));
                }
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset,
                    channel_start: channel_count,
                    channels: channels.clone(),
                    is_end_site: pending_end,
                });
                channel_count += channels.len();
                stack.push(joints.len() - 1);
                pending_end = false;
            }
            let word = t.next()?;
            if word.eq_ignore_ascii_case("JOINT") {
                if joints[*stack.last().expect("inside a joint")].is_end_site {
                    return Err(t.err("an End Site cannot have children"));
                }
                pending_name = Some(t.next()?.to_string());
            } else if word.eq_ignore_ascii_case("End") {
                t.expect("Site")?;
                pending_end = true;
                pending_name = Some(String::new());
            } else if word == "}" {
                stack.pop();
                if stack.is_empty() {
                    break;
                }
            } else {
                t.pos -= 1;
                return Err(t.err(format!("expected JOINT, End Site or '}}', found '{word}'")));
            }
        }
        if t.peek().map(|w| w.eq_ignore_ascii_case("ROOT")) == Some(true) {
            return Err(t.err("several ROOTs: only single-skeleton files are supported"));
        }
        t.expect("MOTION")?;
        t.expect("Frames:")?;
        let frames = t.number()?;
        if frames < 0.0 || frames.fract() != 0.0 || frames > 10_000_000.0 {
            return Err(t.err(format!("frame count {frames} is not a whole number")));
        }
        let frames = frames as usize;
        t.expect("Frame")?;
        t.expect("Time:")?;
        let frame_time_s = t.number()?;
        if !(frame_time_s > 0.0 && frame_time_s < 10.0) {
            return Err(t.err(format!("frame time {frame_time_s} s is not positive")));
        }
        let need = frames
            .checked_mul(channel_count)
            .ok_or_else(|| t.err("frame data too large"))?;
        let available = t.toks.len() - t.pos;
        if available < need {
            return Err(t.err(format!(
                "{frames} frames × {channel_count} channels need {need} values, the file has {available}"
            )));
        }
        let mut values = Vec::with_capacity(need);
        for _ in 0..need {
            values.push(t.number()?);
        }
        if t.pos < t.toks.len() {
            return Err(t.err(format!(
                "{} values after the last frame",
                t.toks.len() - t.pos
            )));
        }
        Ok(Bvh {
            joints,
            frame_time_s,
            values,
            channel_count,
            frame_count: frames,
        })
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Local rotation and translation of every joint at a frame.
    pub fn local_pose(&self, frame: usize) -> Vec<(DQuat, DVec3)> {
        let vals = &self.values[frame * self.channel_count..(frame + 1) * self.channel_count];
        self.joints
            .iter()
            .map(|j| {
                let mut q = DQuat::IDENTITY;
                let mut t = j.offset;
                for (k, ch) in j.channels.iter().enumerate() {
                    let v = vals[j.channel_start + k];
                    match ch {
                        Channel::Xposition => t.x += v,
                        Channel::Yposition => t.y += v,
                        Channel::Zposition => t.z += v,
                        // Channels apply left to right: R = R1 · R2 · R3.
                        Channel::Xrotation => q *= DQuat::from_rotation_x(v.to_radians()),
                        Channel::Yrotation => q *= DQuat::from_rotation_y(v.to_radians()),
                        Channel::Zrotation => q *= DQuat::from_rotation_z(v.to_radians()),
                    }
                }
                (q, t)
            })
            .collect()
    }

    /// Global positions of every joint from local poses (file frame and units).
    pub fn forward_kinematics(&self, local: &[(DQuat, DVec3)]) -> Vec<DVec3> {
        let mut rot = vec![DQuat::IDENTITY; self.joints.len()];
        let mut pos = vec![DVec3::ZERO; self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            let (q, t) = local[i];
            match j.parent {
                None => {
                    rot[i] = q;
                    pos[i] = t;
                }
                Some(p) => {
                    pos[i] = pos[p] + rot[p] * t;
                    rot[i] = rot[p] * q;
                }
            }
        }
        pos
    }

    /// Rotation matrix of the world (Z-up) from the file (Y-up) frame.
    pub fn z_up_from_y_up() -> DMat3 {
        // (x, y, z)_bvh -> (x, -z, y)_world: right-handed, Y up becomes Z up.
        DMat3::from_cols(
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, 0.0, 1.0),
            DVec3::new(0.0, -1.0, 0.0),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TINY: &str = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n JOINT Knee\n {\n  OFFSET 0 -10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 -10 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n0 20 0 0 0 0 0 0 0\n1 20 0 90 0 0 0 0 0\n";

    #[test]
    fn parses_and_does_fk() {
        let b = Bvh::parse(TINY, "tiny").unwrap();
        assert_eq!(b.joints.len(), 3);
        assert_eq!(b.joints[2].name, "Knee/end");
        let p0 = b.forward_kinematics(&b.local_pose(0));
        assert!((p0[2] - DVec3::new(0.0, 0.0, 0.0)).length() < 1e-9);
        // Frame 1: root rotated 90° about Z: the leg points along +X.
        let p1 = b.forward_kinematics(&b.local_pose(1));
        assert!(
            (p1[1] - DVec3::new(11.0, 20.0, 0.0)).length() < 1e-9,
            "{}",
            p1[1]
        );
        assert!((p1[2] - DVec3::new(21.0, 20.0, 0.0)).length() < 1e-9);
    }

    #[test]
    fn errors_name_the_line() {
        let bad = TINY.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Qrotation");
        let e = Bvh::parse(&bad, "tiny").unwrap_err();
        assert_eq!(e.line, 9);
        let short = TINY.replace("1 20 0 90 0 0 0 0 0\n", "1 20 0\n");
        let e = Bvh::parse(&short, "tiny").unwrap_err();
        assert!(e.message.contains("need 18 values"), "{e}");
    }
}
