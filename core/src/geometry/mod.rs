//! Camera geometry: rigid transforms named by their frames, the pinhole model
//! with OpenCV's five-coefficient distortion, projection and back-projection.
//!
//! Conventions (the same as OpenCV's):
//! - world frame: millimetres, right-handed, Z up;
//! - camera frame: X right, Y down, Z forward (along the optical axis), mm;
//! - pixels: the centre of the top-left pixel is (0, 0), u to the right, v down.
//!   A point projecting to `(u, v)` falls in pixel `(round(u), round(v))`.
//!
//! `camera_from_world` maps a point in the world frame to the camera frame:
//! `point_in_camera = R * point_in_world + t` (OpenCV's `rvec`/`tvec`).

pub mod import;
pub mod opencv_yaml;

use glam::{DMat3, DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// A rigid transform `b_from_a`: maps points expressed in frame `a` into frame `b`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Isometry3 {
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Isometry3 {
    pub const IDENTITY: Self = Self {
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
    };

    pub fn new(rotation: DMat3, translation: DVec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Maps a point from the source frame into the target frame.
    #[inline]
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    /// Rotates a direction (no translation).
    #[inline]
    pub fn transform_vector(&self, v: DVec3) -> DVec3 {
        self.rotation * v
    }

    /// The inverse transform (`a_from_b` for `self = b_from_a`).
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }

    /// Composition: `(c_from_b * b_from_a) = c_from_a`.
    pub fn then_after(&self, b_from_a: &Isometry3) -> Isometry3 {
        Isometry3 {
            rotation: self.rotation * b_from_a.rotation,
            translation: self.rotation * b_from_a.translation + self.translation,
        }
    }
}

/// Rodrigues vector (axis × angle, radians) to rotation matrix, as `cv2.Rodrigues`.
pub fn rotation_from_rodrigues(r: DVec3) -> DMat3 {
    let theta = r.length();
    if theta < 1e-12 {
        // First-order: I + [r]x
        return DMat3::from_cols(
            DVec3::new(1.0, r.z, -r.y),
            DVec3::new(-r.z, 1.0, r.x),
            DVec3::new(r.y, -r.x, 1.0),
        );
    }
    DMat3::from_axis_angle(r / theta, theta)
}

/// Rotation matrix to Rodrigues vector (axis × angle, angle in [0, π]).
pub fn rodrigues_from_rotation(m: DMat3) -> DVec3 {
    let q = glam::DQuat::from_mat3(&m).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    let (axis, angle) = q.to_axis_angle();
    if angle.abs() < 1e-15 {
        DVec3::ZERO
    } else {
        axis * angle
    }
}

/// The rotation nearest to `m` in the Frobenius norm (the orthogonal polar
/// factor `U Vᵀ` of its SVD, as `cv2.Rodrigues` takes it), by Newton's
/// iteration `R ← (R + R⁻ᵀ) / 2`.
pub fn nearest_rotation(m: DMat3) -> DMat3 {
    let mut r = m;
    for _ in 0..30 {
        if r.determinant().abs() < 1e-12 {
            break;
        }
        let next = (r + r.inverse().transpose()) * 0.5;
        let delta = (next - r)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()));
        r = next;
        if delta < 1e-15 {
            break;
        }
    }
    r
}

/// How far a 3×3 matrix is from a proper rotation: max |RᵀR − I| entry and |det − 1|.
pub fn rotation_defect(m: DMat3) -> f64 {
    let p = m.transpose() * m - DMat3::IDENTITY;
    let worst = p
        .to_cols_array()
        .iter()
        .fold(0.0f64, |acc, v| acc.max(v.abs()));
    worst.max((m.determinant() - 1.0).abs())
}

/// OpenCV's five-coefficient lens distortion `(k1, k2, p1, p2, k3)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    pub const NONE: Self = Self {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    pub fn from_array(d: [f64; 5]) -> Self {
        Self {
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
        }
    }

    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    pub fn is_zero(&self) -> bool {
        self.to_array().iter().all(|v| *v == 0.0)
    }

    /// Distorts normalised image coordinates `(x/z, y/z)`.
    #[inline]
    pub fn apply(&self, n: DVec2) -> DVec2 {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xy2 = 2.0 * x * y;
        DVec2::new(
            x * radial + self.p1 * xy2 + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + self.p2 * xy2,
        )
    }

    /// Jacobian of [`Self::apply`] at `n`, as columns (d/dx, d/dy).
    pub fn jacobian(&self, n: DVec2) -> (DVec2, DVec2) {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r2
        let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dxx = radial + x * dradial * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x;
        let dxy = x * dradial * 2.0 * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyx = y * dradial * 2.0 * x + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyy = radial + y * dradial * 2.0 * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        (DVec2::new(dxx, dyx), DVec2::new(dxy, dyy))
    }

    /// Inverts [`Self::apply`] by Newton's method. Returns `None` when it does
    /// not converge (a point outside the lens model's valid domain).
    pub fn remove(&self, d: DVec2) -> Option<DVec2> {
        if self.is_zero() {
            return Some(d);
        }
        let mut n = d;
        for _ in 0..50 {
            let f = self.apply(n) - d;
            if f.length_squared() < 1e-26 {
                return Some(n);
            }
            let (cx, cy) = self.jacobian(n);
            let det = cx.x * cy.y - cy.x * cx.y;
            if det.abs() < 1e-12 {
                return None;
            }
            let step = DVec2::new(
                (cy.y * f.x - cy.x * f.y) / det,
                (-cx.y * f.x + cx.x * f.y) / det,
            );
            n -= step;
            if !n.is_finite() {
                return None;
            }
        }
        let f = self.apply(n) - d;
        (f.length_squared() < 1e-18).then_some(n)
    }
}

/// Pinhole intrinsics in pixels plus the image size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `K[0][1]`. OpenCV's `projectPoints` ignores it; real calibrations have 0.
    #[serde(default)]
    pub skew: f64,
    pub distortion: Distortion,
}

impl Intrinsics {
    /// Normalised distorted coordinates to pixels.
    #[inline]
    pub fn to_pixel(&self, d: DVec2) -> DVec2 {
        DVec2::new(
            self.fx * d.x + self.skew * d.y + self.cx,
            self.fy * d.y + self.cy,
        )
    }

    /// Pixels to normalised distorted coordinates.
    #[inline]
    pub fn from_pixel(&self, px: DVec2) -> DVec2 {
        let y = (px.y - self.cy) / self.fy;
        let x = (px.x - self.cx - self.skew * y) / self.fx;
        DVec2::new(x, y)
    }
}

/// Why a point has no image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unprojectable {
    /// On or behind the camera's image plane.
    Behind,
    /// Outside the radius where the distortion polynomial is monotonic:
    /// OpenCV would still return a number there, but a wrong one.
    OutsideLens,
}

/// A calibrated camera: identity, intrinsics and pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub id: String,
    pub intrinsics: Intrinsics,
    pub camera_from_world: Isometry3,
    /// Squared normalised radius beyond which distortion is not trusted.
    #[serde(skip, default = "default_max_r2")]
    max_r2: f64,
}

fn default_max_r2() -> f64 {
    f64::INFINITY
}

impl Camera {
    pub fn new(
        id: impl Into<String>,
        intrinsics: Intrinsics,
        camera_from_world: Isometry3,
    ) -> Self {
        let mut cam = Self {
            id: id.into(),
            intrinsics,
            camera_from_world,
            max_r2: f64::INFINITY,
        };
        cam.max_r2 = cam.compute_max_r2();
        cam
    }

    /// The largest squared normalised radius (up to 4× the image corners'
    /// radius) over which the radial distortion `r·(1 + k1 r² + k2 r⁴ + k3 r⁶)`
    /// is increasing.
    fn compute_max_r2(&self) -> f64 {
        let d = self.intrinsics.distortion;
        if d.is_zero() {
            return f64::INFINITY;
        }
        let i = &self.intrinsics;
        let corners = [
            DVec2::new(-0.5, -0.5),
            DVec2::new(i.width as f64 - 0.5, -0.5),
            DVec2::new(-0.5, i.height as f64 - 0.5),
            DVec2::new(i.width as f64 - 0.5, i.height as f64 - 0.5),
        ];
        let corner_r = corners
            .iter()
            .map(|c| i.from_pixel(*c).length())
            .fold(0.0f64, f64::max);
        let limit = (corner_r * 4.0).max(1e-3);
        let steps = 4000;
        let mut prev = 0.0;
        for s in 1..=steps {
            let r = limit * s as f64 / steps as f64;
            let r2 = r * r;
            let rd = r * (1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)));
            if rd <= prev {
                let r_ok = limit * (s - 1) as f64 / steps as f64;
                return r_ok * r_ok;
            }
            prev = rd;
        }
        limit * limit
    }

    pub fn world_from_camera(&self) -> Isometry3 {
        self.camera_from_world.inverse()
    }

    /// The optical centre in the world frame (mm).
    pub fn centre_in_world(&self) -> DVec3 {
        self.world_from_camera().translation
    }

    /// The optical axis (unit, world frame).
    pub fn axis_in_world(&self) -> DVec3 {
        self.camera_from_world.rotation.transpose() * DVec3::Z
    }

    pub fn width(&self) -> u32 {
        self.intrinsics.width
    }

    pub fn height(&self) -> u32 {
        self.intrinsics.height
    }

    /// Squared normalised radius beyond which the lens model is not trusted.
    pub fn max_normalised_r2(&self) -> f64 {
        self.max_r2
    }

    /// Projects a point given in the camera frame (mm) to pixels.
    #[inline]
    pub fn project_camera_point(&self, p: DVec3) -> Result<DVec2, Unprojectable> {
        if p.z <= 1e-9 {
            return Err(Unprojectable::Behind);
        }
        let n = DVec2::new(p.x / p.z, p.y / p.z);
        if n.length_squared() > self.max_r2 {
            return Err(Unprojectable::OutsideLens);
        }
        Ok(self
            .intrinsics
            .to_pixel(self.intrinsics.distortion.apply(n)))
    }

    /// Projects a point in the world frame (mm) to pixels, like `cv2.projectPoints`.
    #[inline]
    pub fn project(&self, point_in_world: DVec3) -> Result<DVec2, Unprojectable> {
        self.project_camera_point(self.camera_from_world.transform_point(point_in_world))
    }

    /// Back-projects a pixel to the unit direction of its ray in the camera frame.
    pub fn pixel_ray_in_camera(&self, pixel: DVec2) -> Option<DVec3> {
        let d = self.intrinsics.from_pixel(pixel);
        let n = self.intrinsics.distortion.remove(d)?;
        Some(DVec3::new(n.x, n.y, 1.0).normalize())
    }

    /// Back-projects a pixel to a ray in the world frame: (origin, unit direction).
    pub fn pixel_ray_in_world(&self, pixel: DVec2) -> Option<(DVec3, DVec3)> {
        let dir_cam = self.pixel_ray_in_camera(pixel)?;
        let w = self.world_from_camera();
        Some((w.translation, w.transform_vector(dir_cam)))
    }

    /// Back-projects a pixel at a given depth (distance along the optical axis, mm).
    pub fn unproject(&self, pixel: DVec2, depth_mm: f64) -> Option<DVec3> {
        let d = self.intrinsics.from_pixel(pixel);
        let n = self.intrinsics.distortion.remove(d)?;
        let p_cam = DVec3::new(n.x * depth_mm, n.y * depth_mm, depth_mm);
        Some(self.world_from_camera().transform_point(p_cam))
    }

    /// Whether a pixel position lies inside the image (pixel edges at ±0.5).
    pub fn in_image(&self, px: DVec2) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < self.intrinsics.width as f64 - 0.5
            && px.y < self.intrinsics.height as f64 - 0.5
    }

    /// A camera at `eye` looking at `target`, with world Z up projected as image up.
    pub fn look_at(
        id: impl Into<String>,
        intrinsics: Intrinsics,
        eye: DVec3,
        target: DVec3,
    ) -> Self {
        let z = (target - eye).normalize();
        let up = DVec3::Z;
        let mut x = z.cross(up);
        if x.length_squared() < 1e-12 {
            x = DVec3::X;
        }
        let x = x.normalize();
        let y = z.cross(x);
        // Rows of camera_from_world rotation are the camera axes in world coords.
        let rotation = DMat3::from_cols(x, y, z).transpose();
        let translation = -(rotation * eye);
        Self::new(id, intrinsics, Isometry3::new(rotation, translation))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(dist: Distortion) -> Camera {
        let intr = Intrinsics {
            width: 648,
            height: 490,
            fx: 600.0,
            fy: 605.0,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
            distortion: dist,
        };
        Camera::look_at(
            "c",
            intr,
            DVec3::new(3000.0, -2000.0, 2800.0),
            DVec3::new(0.0, 0.0, 1000.0),
        )
    }

    #[test]
    fn rodrigues_round_trip() {
        for r in [
            DVec3::new(0.1, -0.2, 0.3),
            DVec3::new(-1.5188, -1.6527, 0.2325),
            DVec3::new(3.0, 0.1, 0.0),
            DVec3::ZERO,
        ] {
            let m = rotation_from_rodrigues(r);
            assert!(rotation_defect(m) < 1e-12);
            let back = rodrigues_from_rotation(m);
            assert!((back - r).length() < 1e-9, "{r} -> {back}");
        }
    }

    #[test]
    fn look_at_centres_target() {
        let c = cam(Distortion::NONE);
        let px = c.project(DVec3::new(0.0, 0.0, 1000.0)).unwrap();
        assert!((px - DVec2::new(320.0, 240.0)).length() < 1e-9);
        // World up is image up (smaller v).
        let up = c.project(DVec3::new(0.0, 0.0, 1500.0)).unwrap();
        assert!(up.y < px.y);
        assert!((c.centre_in_world() - DVec3::new(3000.0, -2000.0, 2800.0)).length() < 1e-9);
    }

    #[test]
    fn backprojection_inverts_projection_with_distortion() {
        let c = cam(Distortion::from_array([-0.21, 0.07, 0.001, -0.0005, -0.01]));
        for p in [
            DVec3::new(0.0, 0.0, 1000.0),
            DVec3::new(700.0, -400.0, 100.0),
            DVec3::new(-900.0, 800.0, 2000.0),
        ] {
            let px = c.project(p).unwrap();
            let (o, d) = c.pixel_ray_in_world(px).unwrap();
            // distance from p to the ray
            let v = p - o;
            let off = v - d * v.dot(d);
            assert!(off.length() < 1e-6, "{p}: {}", off.length());
        }
    }

    #[test]
    fn behind_camera_is_rejected() {
        let c = cam(Distortion::NONE);
        let behind = c.centre_in_world() - c.axis_in_world() * 100.0;
        assert_eq!(c.project(behind), Err(Unprojectable::Behind));
    }

    #[test]
    fn distortion_domain_is_limited() {
        // Strong barrel distortion folds back beyond some radius.
        let c = cam(Distortion::from_array([-0.5, 0.0, 0.0, 0.0, 0.0]));
        let r2 = c.max_normalised_r2();
        assert!(r2.is_finite());
        // r (1 - 0.5 r^2) peaks at r^2 = 2/3.
        assert!((r2 - 2.0 / 3.0).abs() < 0.01, "{r2}");
    }
}
