//! Virtual cameras: each renders its view of the simulated room (simcams'
//! renderer) when a pulse arrives on the trigger wire, and reports it as a
//! real camera would — its own frame counter (starting anywhere) and its own
//! timestamp — so the sync barrier treats it exactly like hardware.
//!
//! The [`Scene`] is what the room shows at each pulse: the empty room for
//! the first `background` pulses (the background model learns it), then the
//! person, starting with the T-pose and looping the motion. The wire
//! datagram's pulse number only picks that instant of the scene.

use super::{CameraCounters, CameraError, CameraSource, DropLog, DropReason, Frame, FramePool};
use crate::clock::now_us;
use crossbeam_channel::{Receiver, Sender};
use simcams::render::{RenderSettings, Renderer};
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use voxcap_core::config::Volume;
use voxcap_core::rig::Rig;
use voxcap_core::skeleton::JointPositions;

/// What the simulated room shows.
pub struct Scene {
    pub rig: Rig,
    /// Pulses `1..=background` show the empty room.
    pub background: u64,
    /// The person's poses, one per pulse after the background: the T-pose,
    /// the blend into the motion, the motion. Later passes loop from
    /// `loop_start` (the motion's first frame, or 0 when every pass opens
    /// with the T-pose); the sequence ends where the
    /// motion comes nearest to that frame again (see `natural_end`), and
    /// its last second blends into it, so the person never jumps.
    pub poses: Vec<JointPositions>,
    pub loop_start: usize,
    pub settings: RenderSettings,
}

impl Scene {
    /// `motion` (a BVH path or `builtin:NAME`) in `volume`, `seconds` long
    /// before it loops; each pass opens with the T-pose when `tpose_each_pass`.
    pub fn new(
        rig: &Rig,
        motion: &str,
        volume: &Volume,
        background: u64,
        (seconds, tpose_each_pass): (f64, bool),
        seed: u64,
    ) -> anyhow::Result<Scene> {
        let frames = (seconds * rig.rate_hz).round().max(1.0) as usize;
        let job = simcams::session::RenderJob {
            motion: motion.into(),
            frames,
            background_frames: background as usize,
            masks: false,
            codec: voxcap_core::session::Codec::Raw,
            settings: RenderSettings {
                seed,
                ..Default::default()
            },
            volume: *volume,
        };
        let (mut poses, _) = simcams::session::job_poses(&job, rig.rate_hz)?;
        use simcams::motion::timeline::{TPOSE_BLEND_S, TPOSE_HOLD_S};
        let loop_start =
            (((TPOSE_HOLD_S + TPOSE_BLEND_S) * rig.rate_hz).round() as usize).min(poses.len() - 1);
        let end = natural_end(&poses, loop_start);
        poses.truncate(end);
        let loop_start = if tpose_each_pass { 0 } else { loop_start };
        seam_into(&mut poses, loop_start, rig.rate_hz.round() as usize);
        Ok(Scene {
            rig: rig.clone(),
            background,
            poses,
            loop_start,
            settings: job.settings,
        })
    }

    /// The person at `pulse` (1-based), or `None` for the empty room.
    pub fn pose_at(&self, pulse: u64) -> Option<&JointPositions> {
        if pulse <= self.background || self.poses.is_empty() {
            return None;
        }
        let k = (pulse - self.background - 1) as usize;
        let n = self.poses.len();
        let k = if k < n {
            k
        } else {
            self.loop_start + (k - n) % (n - self.loop_start)
        };
        Some(&self.poses[k])
    }
}

/// Where the sequence ends so that the loop back to `poses[loop_start]` is
/// nearest to a step the motion itself takes: the frame `e` in the second
/// half of the motion whose pose and velocity are closest to those at
/// `loop_start` (the loop then runs `loop_start..e`, and `poses[e]` would
/// have been the pose after the last). A periodic motion loops at a whole
/// number of its cycles, so the seam blend has little left to hide.
fn natural_end(poses: &[JointPositions], loop_start: usize) -> usize {
    let n = poses.len();
    if n < loop_start + 4 {
        return n;
    }
    let (a, a1) = (&poses[loop_start], &poses[loop_start + 1]);
    // A velocity mismatch of 1 mm per pulse costs as much as 8 mm of pose.
    const VELOCITY_WEIGHT: f64 = 8.0;
    let cost = |e: usize| -> f64 {
        let (b, b0) = (&poses[e], &poses[e - 1]);
        (0..a.0.len())
            .map(|j| {
                (b.0[j] - a.0[j]).length()
                    + VELOCITY_WEIGHT * ((b.0[j] - b0.0[j]) - (a1.0[j] - a.0[j])).length()
            })
            .sum()
    };
    let first = loop_start + (n - loop_start) / 2;
    // The last sequence end (`n`) has no pose after it to compare; ties go
    // to the longer loop.
    (first..n)
        .rev()
        .map(|e| (e, cost(e)))
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .map_or(n, |(e, _)| e)
}

/// Blends the last `seam` poses (at most half the loop) into
/// `poses[loop_start]`: the root moves there in a straight line and every
/// bone turns to its direction there, with a smooth weight, so the pose
/// after the last is a small step from it.
fn seam_into(poses: &mut [JointPositions], loop_start: usize, seam: usize) {
    let n = poses.len();
    let seam = seam.min((n - loop_start) / 2);
    if seam == 0 {
        return;
    }
    let lengths = voxcap_core::skeleton::BoneLengths::median_of(poses);
    let target = voxcap_core::skeleton::BoneDirections::from_positions(&poses[loop_start]);
    for (i, p) in poses[n - seam..].iter_mut().enumerate() {
        // Smoothstep from 0 (the seam's first pose unchanged) towards 1 (the
        // loop's first pose, one step after the seam's last).
        let x = (i + 1) as f64 / (seam + 1) as f64;
        let w = x * x * (3.0 - 2.0 * x);
        let d = voxcap_core::skeleton::BoneDirections::from_positions(p);
        *p = d.blend(&target, w).to_positions(&lengths);
    }
}

/// Edges a wire-driven camera (virtual or replayed) has not yet taken.
///
/// A real camera ignores a trigger that comes while it is still busy with
/// the last one. A virtual camera is busy only while the host renders its
/// frame, on cores it shares with the recorder, so a host stall would make
/// it miss triggers no camera of the room would. Its edges therefore queue
/// here, in order, up to [`TriggerLine::DEPTH`]; an edge beyond that is
/// dropped and counted as the camera's missed trigger
/// ([`DropReason::MissedTrigger`]), never lost silently. Edges that come
/// while the camera is closed are discarded when it opens, uncounted: a
/// closed camera is not acquiring (the barrier counts its missing framesets).
pub struct TriggerLine {
    edges: Receiver<(u32, u64)>,
    missed: Arc<AtomicU64>,
}

/// The wire listener's end of a [`TriggerLine`].
pub struct TriggerTap {
    edges: Sender<(u32, u64)>,
    missed: Arc<AtomicU64>,
}

impl TriggerLine {
    /// Edges a camera may have waiting: half a second at 30 Hz.
    pub const DEPTH: usize = 16;

    pub fn new() -> (TriggerTap, TriggerLine) {
        let (tx, rx) = crossbeam_channel::bounded(Self::DEPTH);
        let missed = Arc::new(AtomicU64::new(0));
        (
            TriggerTap {
                edges: tx,
                missed: missed.clone(),
            },
            TriggerLine { edges: rx, missed },
        )
    }

    /// Forgets the edges that came while the camera was closed.
    pub fn open(&self) {
        while self.edges.try_recv().is_ok() {}
        self.missed.store(0, Ordering::Relaxed);
    }

    /// The next edge (pulse, host µs), waiting at most `timeout`; first
    /// counts the edges dropped since the last call.
    pub fn next(
        &self,
        camera: &str,
        timeout: Duration,
        counters: &CameraCounters,
        logged: &mut DropLog,
    ) -> Option<(u32, u64)> {
        let missed = self.missed.swap(0, Ordering::Relaxed);
        counters.dropped_n(camera, DropReason::MissedTrigger, missed, logged);
        self.edges.recv_timeout(timeout).ok()
    }
}

impl TriggerTap {
    /// Queues `edge`; a full queue drops it, counted.
    pub fn fire(&self, edge: (u32, u64)) {
        if let Err(crossbeam_channel::TrySendError::Full(_)) = self.edges.try_send(edge) {
            self.missed.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Receives trigger-wire datagrams on one UDP socket and fans them out to
/// the virtual cameras' [`TriggerLine`]s.
pub struct WireListener {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    pub addr: SocketAddr,
    pub received: Arc<AtomicU64>,
}

impl WireListener {
    pub fn start(bind: SocketAddr, cameras: Vec<TriggerTap>) -> std::io::Result<WireListener> {
        let sock = UdpSocket::bind(bind)?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))?;
        let addr = sock.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let received = Arc::new(AtomicU64::new(0));
        let (s2, r2) = (stop.clone(), received.clone());
        let thread = std::thread::Builder::new()
            .name("trigger-wire".into())
            .spawn(move || {
                let mut buf = [0u8; 64];
                while !s2.load(Ordering::Relaxed) {
                    let Ok((n, _)) = sock.recv_from(&mut buf) else {
                        continue;
                    };
                    let Some(edge) = simcams::triggerbox::parse_wire(&buf[..n]) else {
                        continue;
                    };
                    r2.fetch_add(1, Ordering::Relaxed);
                    for c in &cameras {
                        c.fire(edge);
                    }
                }
            })?;
        Ok(WireListener {
            stop,
            thread: Some(thread),
            addr,
            received,
        })
    }
}

impl Drop for WireListener {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One virtual camera.
pub struct VirtualCamera {
    id: String,
    index: u16,
    scene: Arc<Scene>,
    renderer: Option<Renderer>,
    edges: TriggerLine,
    counter: u64,
    width: u32,
    height: u32,
    /// Set to make the camera fail (tests of camera loss): it reports an
    /// error and refuses to open until cleared.
    pub unplugged: Arc<AtomicBool>,
}

impl VirtualCamera {
    pub fn new(scene: Arc<Scene>, index: usize, edges: TriggerLine) -> Self {
        let cam = &scene.rig.cameras[index];
        Self {
            id: cam.id.clone(),
            index: index as u16,
            width: cam.width(),
            height: cam.height(),
            renderer: None,
            edges,
            // Cameras count from wherever they were when powered up.
            counter: 1000 + 7919 * index as u64,
            scene,
            unplugged: Arc::new(AtomicBool::new(false)),
        }
    }
}

impl CameraSource for VirtualCamera {
    fn id(&self) -> &str {
        &self.id
    }

    fn open(&mut self) -> Result<(), CameraError> {
        if self.unplugged.load(Ordering::Relaxed) {
            return Err(CameraError::Open {
                camera: self.id.clone(),
                reason: "unplugged".into(),
            });
        }
        if self.renderer.is_none() {
            self.renderer = Some(Renderer::for_camera(
                &self.scene.rig,
                self.index as usize,
                self.scene.settings.clone(),
            ));
        }
        self.edges.open();
        Ok(())
    }

    fn next_frame(
        &mut self,
        pool: &Arc<FramePool>,
        timeout: Duration,
        counters: &CameraCounters,
        logged: &mut DropLog,
    ) -> Result<Option<Frame>, CameraError> {
        if self.unplugged.load(Ordering::Relaxed) {
            return Err(CameraError::Failed {
                camera: self.id.clone(),
                reason: "unplugged".into(),
            });
        }
        let Some((pulse, fired_us)) = self.edges.next(&self.id, timeout, counters, logged) else {
            return Ok(None);
        };
        self.counter += 1;
        let Some(mut buf) = pool.take() else {
            counters.dropped(&self.id, DropReason::NoBuffer, logged);
            return Ok(None);
        };
        let r = self.renderer.as_mut().expect("opened");
        r.set_pose(self.scene.pose_at(pulse as u64));
        r.render(0, pulse as u64, &mut buf, None);
        Ok(Some(Frame {
            camera: self.index,
            frame_counter: self.counter,
            camera_timestamp_us: fired_us as i64,
            arrival_us: now_us(),
            width: self.width,
            height: self.height,
            pixels: buf,
        }))
    }

    fn close(&mut self) {}

    fn frame_bytes(&self) -> usize {
        (self.width * self.height) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use voxcap_core::skeleton::Joint;

    #[test]
    fn a_full_trigger_line_counts_the_edges_it_drops_and_keeps_the_order() {
        let (tap, line) = TriggerLine::new();
        let counters = CameraCounters::default();
        let mut logged = [false; DropReason::COUNT];
        for p in 1..=TriggerLine::DEPTH as u32 + 3 {
            tap.fire((p, 1000 * p as u64));
        }
        let t = Duration::from_millis(1);
        let got: Vec<u32> = std::iter::from_fn(|| line.next("cam00", t, &counters, &mut logged))
            .map(|e| e.0)
            .collect();
        assert_eq!(got, (1..=TriggerLine::DEPTH as u32).collect::<Vec<_>>());
        assert_eq!(counters.snapshot().missed_triggers, 3);
        assert_eq!(
            logged.map(u8::from),
            DropReason::ALL.map(|r| u8::from(r == DropReason::MissedTrigger))
        );
        // Edges from while the camera was closed are neither kept nor counted.
        for p in 0..TriggerLine::DEPTH as u32 + 5 {
            tap.fire((p, 0));
        }
        line.open();
        assert_eq!(line.next("cam00", t, &counters, &mut logged), None);
        assert_eq!(counters.snapshot().missed_triggers, 3);
    }

    /// The largest move of any joint from pulse `k` to `k + 1`, mm.
    fn step_mm(scene: &Scene, k: u64) -> f64 {
        let (a, b) = (scene.pose_at(k).unwrap(), scene.pose_at(k + 1).unwrap());
        Joint::ALL
            .iter()
            .map(|j| (a.get(*j) - b.get(*j)).length())
            .fold(0.0, f64::max)
    }

    /// With 10 background pulses: the largest step across the seam and two
    /// wraps is at most 1.5 times the largest within the motion (from pulse
    /// `motion_from` to the seam's last second), and the person does move.
    fn assert_no_jump_across_the_loop(scene: &Scene, motion_from: u64) {
        let n = scene.poses.len() as u64;
        let within = (motion_from..10 + n - 31)
            .map(|k| step_mm(scene, k))
            .fold(0.0, f64::max);
        let across = (10 + n - 31..10 + 3 * n)
            .map(|k| step_mm(scene, k))
            .fold(0.0, f64::max);
        assert!(within > 10.0, "the person moves: {within:.0} mm per pulse");
        assert!(
            across <= 1.5 * within,
            "{across:.0} mm in one pulse across the loop, {within:.0} within the motion"
        );
    }

    #[test]
    fn the_walk_loops_at_whole_cycles() {
        let cfg = voxcap_core::config::Config::embedded();
        let scene =
            Scene::new(&cfg.rig, "builtin:walk", &cfg.volume, 10, (20.0, false), 1).unwrap();
        // The unblended sequence, 20 s long as asked.
        let job = simcams::session::RenderJob {
            motion: "builtin:walk".into(),
            frames: 600,
            background_frames: 10,
            masks: false,
            codec: voxcap_core::session::Codec::Raw,
            settings: RenderSettings::default(),
            volume: cfg.volume,
        };
        let (raw, _) = simcams::session::job_poses(&job, cfg.rig.rate_hz).unwrap();
        let gap = |e: usize| {
            Joint::ALL
                .iter()
                .map(|j| (raw[e].get(*j) - raw[scene.loop_start].get(*j)).length())
                .fold(0.0, f64::max)
        };
        let end = scene.poses.len();
        assert!(end < raw.len() && end > raw.len() / 2, "ends at {end}");
        // The walk circles the room in about 4 s: 20 s is 4.7 laps, so the
        // person would end a metre from where the loop begins. A loop at a
        // whole number of laps ends near it (the stride is then off by a
        // fraction of a cycle: the gait is not a whole number of strides a lap).
        let (natural, fixed) = (gap(end), gap(raw.len() - 1));
        assert!(
            natural < 150.0,
            "{natural:.0} mm from the loop's first pose"
        );
        assert!(fixed > 500.0, "a 20 s loop would jump {fixed:.0} mm");
    }

    #[test]
    fn the_looped_person_never_jumps() {
        let cfg = voxcap_core::config::Config::embedded();
        let scene = Scene::new(&cfg.rig, "builtin:walk", &cfg.volume, 10, (6.0, false), 1).unwrap();
        let n = scene.poses.len() as u64;
        assert_eq!(scene.pose_at(10), None);
        // The first pass opens with the T-pose; later passes start at the motion.
        assert_eq!(scene.pose_at(11), Some(&scene.poses[0]));
        assert_eq!(scene.pose_at(11 + n), Some(&scene.poses[scene.loop_start]));
        // Within the motion, and across two wraps.
        assert_no_jump_across_the_loop(&scene, 11 + scene.loop_start as u64);
    }

    #[test]
    fn with_the_t_pose_each_pass_every_pass_opens_with_it() {
        let cfg = voxcap_core::config::Config::embedded();
        let scene = Scene::new(&cfg.rig, "builtin:walk", &cfg.volume, 10, (6.0, true), 1).unwrap();
        let n = scene.poses.len() as u64;
        assert_eq!(scene.loop_start, 0);
        for pass in 0..3 {
            assert_eq!(scene.pose_at(11 + pass * n), Some(&scene.poses[0]));
        }
        // The T-pose is held, then the motion; the last second walks back
        // into the T-pose without a jump.
        let hold = (simcams::motion::timeline::TPOSE_HOLD_S * cfg.rig.rate_hz) as u64;
        assert_eq!(scene.pose_at(11 + hold - 1), Some(&scene.poses[0]));
        assert_no_jump_across_the_loop(&scene, 11 + hold);
    }
}
