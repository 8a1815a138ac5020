//! The synthetic person: a body built from tapered limbs, an elliptic torso,
//! an ellipsoid head, hands and feet, posed from the 18 joints. Its shape is
//! deliberately *not* the tracker's (12 cylinders and a sphere), so the
//! tracker is measured against a body it does not model exactly.

use glam::{Mat3, Vec3};
use voxcap_core::skeleton::{Joint, JointPositions};

/// Surface kinds, in their local unit frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// The unit sphere.
    Ellipsoid,
    /// `x² + y² = (1 + k z)²` for `z ∈ [0, 1]`, with flat caps.
    Cone { k: f32 },
}

/// A body part: a shape placed by an affine map, with a grey albedo.
#[derive(Clone, Copy, Debug)]
pub struct Part {
    pub shape: Shape,
    /// world_from_local linear part (columns scale and orient the unit shape), mm.
    pub linear: Mat3,
    /// world_from_local translation (the local origin in the world), mm.
    pub origin: Vec3,
    /// 0..255 reflectance.
    pub albedo: f32,
    /// Bounding sphere in the world.
    pub bound_centre: Vec3,
    pub bound_radius: f32,
}

/// Body dimensions, mm.
#[derive(Clone, Copy, Debug)]
pub struct BodyShape {
    pub upper_arm_r: [f32; 2],
    pub forearm_r: [f32; 2],
    pub thigh_r: [f32; 2],
    pub shank_r: [f32; 2],
    pub neck_r: [f32; 2],
    /// Torso half-width (side to side) and half-depth (front to back) at the chest.
    pub chest: [f32; 2],
    /// The same at the waist.
    pub waist: [f32; 2],
    /// Head semi-axes: side, front-back, up.
    pub head: [f32; 3],
    /// Hand: half-length, half-width, half-thickness.
    pub hand: [f32; 3],
    /// Foot: half-length, half-width, half-height.
    pub foot: [f32; 3],
}

impl Default for BodyShape {
    fn default() -> Self {
        Self {
            upper_arm_r: [50.0, 40.0],
            forearm_r: [40.0, 29.0],
            thigh_r: [82.0, 54.0],
            shank_r: [54.0, 38.0],
            neck_r: [56.0, 50.0],
            chest: [155.0, 105.0],
            waist: [135.0, 95.0],
            head: [78.0, 96.0, 112.0],
            hand: [88.0, 44.0, 18.0],
            foot: [128.0, 46.0, 38.0],
        }
    }
}

const SKIN: f32 = 205.0;
const SHIRT: f32 = 225.0;
const TROUSERS: f32 = 180.0;
const SHOES: f32 = 200.0;
const HAIR: f32 = 130.0;

fn v(p: glam::DVec3) -> Vec3 {
    p.as_vec3()
}

/// An orthonormal frame with `z` along `axis` and `x` as close to `hint` as possible.
fn frame(axis: Vec3, hint: Vec3) -> (Vec3, Vec3, Vec3) {
    let z = axis.normalize_or(Vec3::Z);
    let mut x = hint - z * hint.dot(z);
    if x.length_squared() < 1e-6 {
        x = z.any_orthonormal_vector();
    }
    let x = x.normalize();
    let y = z.cross(x);
    (x, y, z)
}

fn ellipsoid(centre: Vec3, axes: (Vec3, Vec3, Vec3), semi: [f32; 3], albedo: f32) -> Part {
    let linear = Mat3::from_cols(axes.0 * semi[0], axes.1 * semi[1], axes.2 * semi[2]);
    Part {
        shape: Shape::Ellipsoid,
        linear,
        origin: centre,
        albedo,
        bound_centre: centre,
        bound_radius: semi[0].max(semi[1]).max(semi[2]),
    }
}

fn sphere(centre: Vec3, r: f32, albedo: f32) -> Part {
    ellipsoid(centre, (Vec3::X, Vec3::Y, Vec3::Z), [r, r, r], albedo)
}

/// A tapered elliptic limb from `a` (semi-axes `ra`) to `b` (radius scaled by `rb / ra[0]`).
fn cone(a: Vec3, b: Vec3, hint: Vec3, ra: [f32; 2], rb: f32, albedo: f32) -> Part {
    let axis = b - a;
    let len = axis.length().max(1.0);
    let (x, y, _) = frame(axis, hint);
    let linear = Mat3::from_cols(x * ra[0], y * ra[1], axis.normalize_or(Vec3::Z) * len);
    let k = rb / ra[0] - 1.0;
    let rmax = ra[0].max(ra[1]).max(rb.max(rb * ra[1] / ra[0]));
    Part {
        shape: Shape::Cone { k },
        linear,
        origin: a,
        albedo,
        bound_centre: (a + b) * 0.5,
        bound_radius: (len * 0.5).hypot(rmax),
    }
}

/// The body parts for a pose.
pub fn body_parts(p: &JointPositions, s: &BodyShape, out: &mut Vec<Part>) {
    out.clear();
    let j = |x: Joint| v(p.get(x));
    let root = j(Joint::Root);
    let breast = j(Joint::Breast);
    let up = (breast - root).normalize_or(Vec3::Z);
    let left = (j(Joint::LHip) - j(Joint::RHip)).normalize_or(Vec3::Y);
    let shoulder_left = (j(Joint::LShoulder) - j(Joint::RShoulder)).normalize_or(left);
    let fwd = left.cross(up).normalize_or(Vec3::X);
    // Torso: a tapered elliptic trunk from the hips to below the shoulders,
    // a chest ellipsoid and a pelvis ellipsoid.
    let spine = breast - root;
    let trunk_a = root + spine * 0.05;
    let trunk_b = root + spine * 0.82;
    out.push(cone(trunk_a, trunk_b, left, s.waist, s.chest[0], SHIRT));
    // Flatten the taper of the depth: cone() scales both axes by rb/ra.
    let chest_c = root + spine * 0.72;
    let (cx, cy, cz) = frame(up, shoulder_left);
    out.push(ellipsoid(
        chest_c,
        (cx, cy, cz),
        [s.chest[0] * 1.02, s.chest[1] * 1.05, spine.length() * 0.3],
        SHIRT,
    ));
    let (px, py, pz) = frame(up, left);
    out.push(ellipsoid(
        root + up * 10.0,
        (px, py, pz),
        [s.waist[0] * 1.12, s.waist[1] * 1.1, 120.0],
        TROUSERS,
    ));
    // Shoulders.
    for sh in [Joint::LShoulder, Joint::RShoulder] {
        out.push(sphere(j(sh), s.upper_arm_r[0] * 1.15, SHIRT));
    }
    // Neck and head.
    let neck = j(Joint::Neck);
    let head = j(Joint::Head);
    out.push(cone(
        breast - up * 20.0,
        neck,
        fwd,
        [s.neck_r[0], s.neck_r[0] * 0.95],
        s.neck_r[1],
        SKIN,
    ));
    let head_up = (head - neck).normalize_or(up);
    let (hx, hy, hz) = frame(head_up, shoulder_left);
    out.push(ellipsoid(head, (hx, hy, hz), s.head, SKIN));
    // Hair: a cap over the top and back of the head.
    out.push(ellipsoid(
        head + hz * 14.0 - hy * 10.0,
        (hx, hy, hz),
        [s.head[0] * 1.03, s.head[1] * 1.0, s.head[2] * 0.9],
        HAIR,
    ));
    // Arms.
    for (sh, el, wr) in [
        (Joint::LShoulder, Joint::LElbow, Joint::LHand),
        (Joint::RShoulder, Joint::RElbow, Joint::RHand),
    ] {
        let (a, b, c) = (j(sh), j(el), j(wr));
        out.push(cone(
            a,
            b,
            fwd,
            [s.upper_arm_r[0], s.upper_arm_r[0]],
            s.upper_arm_r[1],
            SHIRT,
        ));
        out.push(sphere(b, s.upper_arm_r[1], SKIN));
        out.push(cone(
            b,
            c,
            fwd,
            [s.forearm_r[0], s.forearm_r[0] * 0.9],
            s.forearm_r[1],
            SKIN,
        ));
        out.push(sphere(c, s.forearm_r[1], SKIN));
        let dir = (c - b).normalize_or(-up);
        let (hx, hy, hz) = frame(dir, fwd);
        out.push(ellipsoid(
            c + dir * (s.hand[0] * 0.85),
            (hy, hx, hz),
            [s.hand[1], s.hand[2], s.hand[0]],
            SKIN,
        ));
    }
    // Legs.
    for (hp, kn, an, ft) in [
        (Joint::LHip, Joint::LKnee, Joint::LAnkle, Joint::LFoot),
        (Joint::RHip, Joint::RKnee, Joint::RAnkle, Joint::RFoot),
    ] {
        let (a, b, c, d) = (j(hp), j(kn), j(an), j(ft));
        out.push(sphere(a, s.thigh_r[0] * 0.95, TROUSERS));
        out.push(cone(
            a,
            b,
            fwd,
            [s.thigh_r[0], s.thigh_r[0] * 0.95],
            s.thigh_r[1],
            TROUSERS,
        ));
        out.push(sphere(b, s.thigh_r[1], TROUSERS));
        out.push(cone(
            b,
            c,
            fwd,
            [s.shank_r[0], s.shank_r[0] * 0.95],
            s.shank_r[1],
            TROUSERS,
        ));
        out.push(sphere(c, s.shank_r[1], SHOES));
        // Foot: from the heel behind the ankle to past the ball, sole near the floor.
        let along = d - c;
        let flat = Vec3::new(along.x, along.y, 0.0).normalize_or(fwd);
        let heel = c - flat * 45.0 - Vec3::Z * 45.0;
        let toe = d + flat * 70.0;
        let mid = (heel + toe) * 0.5;
        let axis = (toe - heel).normalize_or(flat);
        let (fx, fy, fz) = frame(axis, Vec3::Z.cross(axis));
        out.push(ellipsoid(
            mid,
            (fx, fy, fz),
            [s.foot[1], s.foot[2], (toe - heel).length() * 0.5],
            SHOES,
        ));
    }
}
