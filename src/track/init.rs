//! Automatic initialisation (the paper's future work): the body profile and
//! the first state, measured from the hull of a T-pose — no manual step.
//!
//! In a T-pose the arms form the widest horizontal band of the body, so they
//! give the height of the shoulders, the left–right axis and the hands; the
//! feet, which point forward, fix which way the person faces; the lower
//! body's width, which falls to the waist's above the hip joints, gives the
//! height of the hips. Positions along straight limbs (elbows, knees) cannot
//! be seen in a T-pose: they come from anthropometric proportions (Drillis &
//! Contini) of the measured segments.
//! Radii are the median distance of each segment's surface voxels from its axis.

use super::fitness::LocalPoints;
use crate::body::{BodyProfile, Cylinder, State};
use crate::carve::Hull;
use glam::{DVec3, Vec3};
use voxcap_core::skeleton::{BoneLengths, Joint, JointPositions};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InitError {
    #[error("too few surface voxels ({0}) for a person")]
    TooFew(usize),
    #[error("no T-pose: {0}")]
    NotTPose(String),
}

fn percentile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    v[((v.len() - 1) as f32 * q).round() as usize]
}

/// What the T-pose measurement found (joints in the world frame, mm).
#[derive(Clone, Debug)]
pub struct TPoseFit {
    pub joints: JointPositions,
    pub profile: BodyProfile,
    pub stature_mm: f64,
    /// Facing direction (unit, horizontal).
    pub forward: DVec3,
}

/// Measures a T-pose from one hull.
pub fn fit_tpose(hull: &Hull, voxel_mm: f64) -> Result<TPoseFit, InitError> {
    let pts = &hull.surface_mm;
    if pts.len() < 500 {
        return Err(InitError::TooFew(pts.len()));
    }
    let mut zs: Vec<f32> = pts.iter().map(|p| p.z).collect();
    let z_top = percentile(&mut zs, 0.999);
    let h = z_top as f64;
    if !(1000.0..2500.0).contains(&h) {
        return Err(InitError::NotTPose(format!(
            "the top of the body is at {h:.0} mm"
        )));
    }
    // Body axis: horizontal centroid of the abdomen band.
    let band = |lo: f64, hi: f64| {
        pts.iter()
            .filter(move |p| (p.z as f64) >= lo * h && (p.z as f64) < hi * h)
    };
    let (mut cx, mut cy, mut n) = (0.0f64, 0.0f64, 0usize);
    for p in band(0.45, 0.62) {
        cx += p.x as f64;
        cy += p.y as f64;
        n += 1;
    }
    if n < 50 {
        return Err(InitError::NotTPose("no torso voxels at hip height".into()));
    }
    let axis = DVec3::new(cx / n as f64, cy / n as f64, 0.0);
    let hdist = |p: &Vec3| ((p.x as f64 - axis.x).powi(2) + (p.y as f64 - axis.y).powi(2)).sqrt();
    // The arms: voxels far from the axis in the upper body.
    let arm: Vec<&Vec3> = pts
        .iter()
        .filter(|p| (p.z as f64) > 0.65 * h && (p.z as f64) < 0.92 * h && hdist(p) > 0.2 * h)
        .collect();
    if arm.len() < 100 {
        return Err(InitError::NotTPose(format!(
            "only {} voxels in outstretched arms",
            arm.len()
        )));
    }
    // Lateral axis: principal horizontal direction of the arm voxels.
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in &arm {
        let (dx, dy) = (p.x as f64 - axis.x, p.y as f64 - axis.y);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let ang = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let mut lateral = DVec3::new(ang.cos(), ang.sin(), 0.0);
    let mut z_arm_v: Vec<f32> = arm.iter().map(|p| p.z).collect();
    let z_arm = percentile(&mut z_arm_v, 0.5) as f64;
    // Both arms must be there: voxels on both sides.
    let proj = |p: &Vec3| (DVec3::new(p.x as f64, p.y as f64, 0.0) - axis).dot(lateral);
    let side_a = arm.iter().filter(|p| proj(p) > 0.0).count();
    let side_b = arm.len() - side_a;
    if side_a < 30 || side_b < 30 {
        return Err(InitError::NotTPose(format!(
            "outstretched arm voxels on one side only ({side_a} / {side_b})"
        )));
    }
    // Forward: the feet point forward of the shanks.
    let perp = DVec3::Z.cross(lateral);
    let mean_along = |lo: f64, hi: f64| {
        let v: Vec<f64> = pts
            .iter()
            .filter(|p| (p.z as f64) >= lo && (p.z as f64) < hi)
            .map(|p| (DVec3::new(p.x as f64, p.y as f64, 0.0) - axis).dot(perp))
            .collect();
        (v.iter().sum::<f64>() / v.len().max(1) as f64, v.len())
    };
    let (feet, nf) = mean_along(0.0, 0.03 * h);
    let (shank, ns) = mean_along(0.12 * h, 0.22 * h);
    if nf < 20 || ns < 20 {
        return Err(InitError::NotTPose(
            "no feet or shanks near the floor".into(),
        ));
    }
    let forward = if feet >= shank { perp } else { -perp };
    // Left is Z × forward (right-handed, Z up).
    let left = DVec3::Z.cross(forward);
    if lateral.dot(left) < 0.0 {
        lateral = -lateral;
    }
    let lat = |p: &Vec3| (DVec3::new(p.x as f64, p.y as f64, 0.0) - axis).dot(lateral);
    // Hand tips: the extremes of the arms along the lateral axis.
    let mut lat_arm: Vec<f32> = arm.iter().map(|p| lat(p) as f32).collect();
    let tip_l = percentile(&mut lat_arm, 0.998) as f64;
    let tip_r = percentile(&mut lat_arm, 0.002) as f64;
    // Torso half-width just below the arms.
    let mut chest: Vec<f32> = pts
        .iter()
        .filter(|p| {
            (p.z as f64) > z_arm - 0.09 * h && (p.z as f64) < z_arm - 0.05 * h && hdist(p) < 0.2 * h
        })
        .map(|p| lat(p) as f32)
        .collect();
    let half_width = ((percentile(&mut chest, 0.98) - percentile(&mut chest, 0.02)) / 2.0) as f64;
    // Hips: the lower body is widest at the greater trochanters, level with
    // the hip joints (the legs below part, the waist above narrows).
    let step = (voxel_mm * 2.0).max(10.0);
    let mut widths: Vec<(f64, f64)> = Vec::new();
    let mut z = 0.38 * h;
    while z < 0.62 * h {
        let mut lats: Vec<f32> = pts
            .iter()
            .filter(|p| (p.z as f64) >= z && (p.z as f64) < z + step && hdist(p) < 0.2 * h)
            .map(|p| lat(p) as f32)
            .collect();
        if lats.len() > 20 {
            let w = (percentile(&mut lats, 0.99) - percentile(&mut lats, 0.01)) as f64;
            widths.push((z + step / 2.0, w));
        }
        z += step;
    }
    if widths.len() < 5 {
        return Err(InitError::NotTPose(
            "no lower body between 0.38 and 0.62 of the stature".into(),
        ));
    }
    // Smooth over three bins. The width is nearly flat from the thighs up
    // to the hips (within 20 mm over 250 mm on the synthetic bodies), so its
    // peak wanders with noise (the widest bin put the hips 53 mm low in one
    // rendering of the walk); the fall above it to the waist is sharp. The
    // hip joints sit 0.033 of the stature below the height where the width
    // has fallen half way from the hips' to the waist's (50–57 mm above the
    // true hips on both synthetic bodies); the widest bin when there is no
    // waist to fall to.
    let smooth: Vec<(f64, f64)> = (1..widths.len() - 1)
        .map(|i| {
            (
                widths[i].0,
                (widths[i - 1].1 + widths[i].1 + widths[i + 1].1) / 3.0,
            )
        })
        .collect();
    let (widest, w_hips) =
        smooth.iter().enumerate().fold(
            (0, f64::MIN),
            |a, (i, b)| if b.1 > a.1 { (i, b.1) } else { a },
        );
    let w_waist = smooth[widest..]
        .iter()
        .map(|b| b.1)
        .fold(f64::MAX, f64::min);
    let half = (w_hips + w_waist) / 2.0;
    let hip_z = if w_hips - w_waist < 10.0 {
        smooth[widest].0
    } else {
        smooth[widest..]
            .windows(2)
            .find(|w| w[1].1 <= half)
            .map_or(smooth[widest].0, |w| {
                let t = (w[0].1 - half) / (w[0].1 - w[1].1).max(1e-9);
                w[0].0 + (w[1].0 - w[0].0) * t - 0.033 * h
            })
    };
    let crotch = hip_z - 0.05 * h;
    // Leg centre lines below the crotch.
    let leg_centre = |sign: f64, lo: f64, hi: f64| -> DVec3 {
        let v: Vec<&Vec3> = pts
            .iter()
            .filter(|p| {
                (p.z as f64) >= lo && (p.z as f64) < hi && lat(p) * sign > 0.0 && hdist(p) < 0.2 * h
            })
            .collect();
        let n = v.len().max(1) as f64;
        v.iter().fold(DVec3::ZERO, |a, p| {
            a + DVec3::new(p.x as f64, p.y as f64, p.z as f64)
        }) / n
    };
    let up = DVec3::Z;
    let ankle_z = 0.045 * h;
    let mut j = JointPositions::default();
    for (sign, hip, knee, ankle, foot) in [
        (1.0, Joint::LHip, Joint::LKnee, Joint::LAnkle, Joint::LFoot),
        (-1.0, Joint::RHip, Joint::RKnee, Joint::RAnkle, Joint::RFoot),
    ] {
        let upper = leg_centre(sign, crotch - 0.12 * h, crotch - 0.04 * h);
        let lower = leg_centre(sign, 0.1 * h, 0.2 * h);
        let at = |zq: f64| {
            let t = (zq - lower.z) / (upper.z - lower.z);
            let q = lower + (upper - lower) * t;
            DVec3::new(q.x, q.y, zq)
        };
        let hp = at(hip_z);
        let an = at(ankle_z);
        j.set(hip, hp);
        j.set(knee, (hp + an) * 0.5);
        j.set(ankle, an);
        j.set(foot, an + forward * 0.075 * h - up * (an.z - 30.0).max(0.0));
    }
    let root = (j.get(Joint::LHip) + j.get(Joint::RHip)) * 0.5;
    j.set(Joint::Root, root);
    // Shoulders, elbows, wrists on the arm line.
    // The shoulder joints sit about at the flanks of the chest, above the armpits.
    let shoulder_off = (half_width + 0.006 * h).max(0.06 * h);
    let centre_top = DVec3::new(axis.x, axis.y, z_arm);
    let hand_len = 0.095 * h;
    for (sign, sh, el, ha, tip) in [
        (1.0, Joint::LShoulder, Joint::LElbow, Joint::LHand, tip_l),
        (-1.0, Joint::RShoulder, Joint::RElbow, Joint::RHand, tip_r),
    ] {
        let s = centre_top + lateral * sign * shoulder_off;
        let wrist = centre_top + lateral * (tip - sign * hand_len);
        j.set(sh, s);
        j.set(el, s + (wrist - s) * 0.56);
        j.set(ha, wrist);
    }
    let breast = (j.get(Joint::LShoulder) + j.get(Joint::RShoulder)) * 0.5;
    j.set(Joint::Breast, breast);
    let head = DVec3::new(axis.x, axis.y, h - 0.065 * h) + forward * 0.01 * h;
    j.set(Joint::Head, head);
    j.set(Joint::Neck, head - up * 0.045 * h);
    let lengths = BoneLengths::of(&j);
    // Radii: median distance of each segment's voxels from its axis.
    let mut radii = [0.0f64; 12];
    let mut lp = LocalPoints::default();
    for c in Cylinder::ALL {
        let a = j.get(c.parent());
        let b = j.get(c.child());
        let len = (b - a).length();
        let dir = (b - a) / len.max(1.0);
        let expect = match c {
            Cylinder::Torso => 0.08 * h,
            Cylinder::Neck => 0.03 * h,
            Cylinder::LThigh | Cylinder::RThigh => 0.04 * h,
            Cylinder::LFoot | Cylinder::RFoot => 0.025 * h,
            _ => 0.025 * h,
        };
        lp.gather(
            hull,
            ((a + b) * 0.5).as_vec3(),
            (len / 2.0 + 3.0 * expect) as f32,
            |_| false,
        );
        let mut d: Vec<f32> = lp
            .points()
            .filter_map(|p| {
                let q = p.as_dvec3() - a;
                let t = q.dot(dir);
                let r = (q - dir * t).length();
                (t > 0.25 * len && t < 0.75 * len && r < 2.5 * expect).then_some(r as f32)
            })
            .collect();
        radii[c.index()] = if d.len() >= 10 {
            percentile(&mut d, 0.5) as f64
        } else {
            expect
        };
    }
    lp.gather(hull, head.as_vec3(), (0.09 * h) as f32, |_| false);
    let mut hd: Vec<f32> = lp
        .points()
        .map(|p| (p.as_dvec3() - head).length() as f32)
        .collect();
    let head_radius = if hd.len() >= 10 {
        percentile(&mut hd, 0.5) as f64
    } else {
        0.06 * h
    };
    let profile = BodyProfile {
        lengths,
        radii,
        head_radius,
    };
    profile.validate().map_err(InitError::NotTPose)?;
    Ok(TPoseFit {
        joints: j,
        profile,
        stature_mm: h,
        forward,
    })
}

/// The initial state of a T-pose fit.
pub fn initial_state(fit: &TPoseFit) -> State {
    State::from_positions(&fit.joints)
}
