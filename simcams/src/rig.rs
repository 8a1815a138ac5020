//! Synthetic rigs: N cameras spread evenly along the ceiling edges of a
//! square room, all aimed at the centre of the capture volume, with one lens
//! (focal length) chosen so the whole volume stays in every image.

use glam::DVec3;
use voxcap_core::config::Volume;
use voxcap_core::geometry::{Camera, Distortion, Intrinsics};
use voxcap_core::rig::Rig;

/// Parameters of a ring rig.
#[derive(Clone, Debug)]
pub struct RingRig {
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    /// Side of the square room, mm (the paper: 7 m).
    pub room_mm: f64,
    /// Height of the cameras (the ceiling edge), mm.
    pub mount_height_mm: f64,
    /// Radial distortion of the lens (OpenCV k1, k2).
    pub k1: f64,
    pub k2: f64,
    /// Fraction of the image kept free around the projected volume.
    pub margin: f64,
    pub name: String,
}

impl RingRig {
    /// The paper's rig: 16 cameras, 648×490, 30 fps, 7 × 7 m room.
    pub fn paper16() -> Self {
        Self {
            cameras: 16,
            width: 648,
            height: 490,
            rate_hz: 30.0,
            room_mm: 7000.0,
            mount_height_mm: 2900.0,
            k1: -0.08,
            k2: 0.012,
            margin: 0.03,
            name: "paper16".into(),
        }
    }

    /// A lighter lab rig: 8 cameras at the same resolution.
    pub fn lab8() -> Self {
        Self {
            cameras: 8,
            name: "lab8".into(),
            ..Self::paper16()
        }
    }

    /// Camera centres: evenly along the square's perimeter, starting at a corner.
    pub fn positions(&self) -> Vec<DVec3> {
        let h = self.room_mm / 2.0;
        let perimeter = 4.0 * self.room_mm;
        (0..self.cameras)
            .map(|i| {
                let s = perimeter * i as f64 / self.cameras as f64;
                let side = (s / self.room_mm).floor() as usize % 4;
                let along = s - side as f64 * self.room_mm;
                let (x, y) = match side {
                    0 => (-h + along, -h),
                    1 => (h, -h + along),
                    2 => (h - along, h),
                    _ => (-h, h - along),
                };
                DVec3::new(x, y, self.mount_height_mm)
            })
            .collect()
    }

    /// Builds the rig for a capture volume.
    pub fn build(&self, volume: &Volume) -> Rig {
        let target = volume.centre_mm();
        let cx = (self.width as f64 - 1.0) / 2.0;
        let cy = (self.height as f64 - 1.0) / 2.0;
        let dist = Distortion::from_array([self.k1, self.k2, 0.0, 0.0, 0.0]);
        let with_f = |f: f64| Intrinsics {
            width: self.width,
            height: self.height,
            fx: f,
            fy: f,
            cx,
            cy,
            skew: 0.0,
            distortion: dist,
        };
        let corners: Vec<DVec3> = (0..8)
            .map(|k| {
                DVec3::new(
                    if k & 1 == 0 {
                        volume.min_mm.x
                    } else {
                        volume.max_mm.x
                    },
                    if k & 2 == 0 {
                        volume.min_mm.y
                    } else {
                        volume.max_mm.y
                    },
                    if k & 4 == 0 {
                        volume.min_mm.z
                    } else {
                        volume.max_mm.z
                    },
                )
            })
            .collect();
        let positions = self.positions();
        let fits = |f: f64| {
            positions.iter().all(|eye| {
                let cam = Camera::look_at("t", with_f(f), *eye, target);
                corners.iter().all(|c| match cam.project(*c) {
                    Ok(px) => {
                        let mx = self.margin * self.width as f64;
                        let my = self.margin * self.height as f64;
                        px.x >= mx
                            && px.x <= self.width as f64 - 1.0 - mx
                            && px.y >= my
                            && px.y <= self.height as f64 - 1.0 - my
                    }
                    Err(_) => false,
                })
            })
        };
        // Largest focal length (to 0.25 px) that keeps the volume in every view.
        let (mut lo, mut hi) = (10.0f64, 20_000.0f64);
        while hi - lo > 0.25 {
            let mid = (lo + hi) / 2.0;
            if fits(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let f = (lo * 4.0).floor() / 4.0;
        let cameras = positions
            .iter()
            .enumerate()
            .map(|(i, eye)| Camera::look_at(format!("cam{i:02}"), with_f(f), *eye, target))
            .collect();
        Rig {
            name: self.name.clone(),
            rate_hz: self.rate_hz,
            cameras,
        }
    }

    /// A comment describing the rig, for the top of its file.
    pub fn describe(&self, volume: &Volume, rig: &Rig) -> String {
        format!(
            "voxcap rig \"{}\": {} cameras, {}x{} px, {} Hz, evenly on the ceiling edges\n\
             of a {:.1} x {:.1} m room at {:.2} m, aimed at the centre of the capture volume\n\
             [{:.0}, {:.0}, {:.0}]..[{:.0}, {:.0}, {:.0}] mm. One lens for all: f = {} px,\n\
             k1 = {}, k2 = {}. Generated by `simcams rig`. Extrinsics: x_cam = R x_world + t (mm).",
            rig.name,
            self.cameras,
            self.width,
            self.height,
            self.rate_hz,
            self.room_mm / 1000.0,
            self.room_mm / 1000.0,
            self.mount_height_mm / 1000.0,
            volume.min_mm.x,
            volume.min_mm.y,
            volume.min_mm.z,
            volume.max_mm.x,
            volume.max_mm.y,
            volume.max_mm.z,
            rig.cameras[0].intrinsics.fx,
            self.k1,
            self.k2
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The embedded room's capture volume (also the render tests').
    pub(crate) fn volume() -> Volume {
        Volume {
            min_mm: DVec3::new(-1000.0, -1000.0, 0.0),
            max_mm: DVec3::new(1000.0, 1000.0, 2200.0),
            voxel_mm: 5.0,
        }
    }

    #[test]
    fn paper16_sees_the_whole_volume() {
        let v = volume();
        let rig = RingRig::paper16().build(&v);
        assert_eq!(rig.cameras.len(), 16);
        for cam in &rig.cameras {
            let p = cam.centre_in_world();
            // On the room's edge, at the ceiling.
            assert!((p.x.abs() - 3500.0).abs() < 1e-6 || (p.y.abs() - 3500.0).abs() < 1e-6);
            assert!((p.z - 2900.0).abs() < 1e-6);
            for k in 0..8 {
                let c = DVec3::new(
                    if k & 1 == 0 { -1000.0 } else { 1000.0 },
                    if k & 2 == 0 { -1000.0 } else { 1000.0 },
                    if k & 4 == 0 { 0.0 } else { 2200.0 },
                );
                assert!(cam.in_image(cam.project(c).unwrap()));
            }
        }
    }
}
