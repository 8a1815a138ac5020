//! Tracking against ground truth: sessions rendered through the paper16 rig
//! at 5 mm, replayed through the whole pipeline (`voxcap::replay`), scored
//! after the T-pose. The floors asserted here are the ones the tracker meets
//! today on the built-in motions; the CMU sessions are measured by
//! `voxcap replay --report` and reported in the docs, not asserted (they do
//! not meet the tracking issue's floors yet).

mod common;

use std::path::Path;
use voxcap::replay::{ReplayOptions, Report, replay};
use voxcap_core::config::Config;
use voxcap_core::rig::Rig;

fn run(rig: &str, motion: &str, frames: usize) -> Report {
    let dir = tempfile::tempdir().unwrap();
    let rig = Rig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/rigs")
            .join(rig),
    )
    .unwrap();
    let cfg = Config::embedded();
    let s = dir.path().join("s");
    common::render(&rig, motion, frames, cfg.volume, &s);
    let poses = dir.path().join("poses.jsonl");
    let opts = ReplayOptions {
        fast: true,
        poses: Some(poses.clone()),
        report: None,
        skip_s: 1.5,
        ..Default::default()
    };
    let report = replay(&s, &cfg, &opts).unwrap();
    // Every tracked frameset produced one JSONL line with all 18 joints.
    let text = std::fs::read_to_string(&poses).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.len(),
        report.tracked,
        "{motion}: one pose line per tracked frameset"
    );
    for l in &lines {
        assert_eq!(l["joints"].as_object().unwrap().len(), 18);
        assert!(l["pulse"].is_u64() && l["t_us"].is_u64());
    }
    let a = report
        .accuracy
        .as_ref()
        .expect("rendered sessions carry ground truth");
    eprintln!(
        "{motion}: {} frames, MPJPE {:.1} mm, p95 {:.1}, max {:.1}, lost {}; prediction GM(1,1) {:.4} vs constant velocity {:.4}",
        a.frames,
        a.mpjpe_mm,
        a.p95_mm,
        a.max_mm,
        a.lost_frames,
        report.prediction.gm11.mean,
        report.prediction.constant_velocity.mean
    );
    report
}

/// `max_lost`: frames with a joint over 150 mm off (the target is zero).
fn assert_floors(r: &Report, motion: &str, mpjpe: f64, p95: f64, max_lost: usize) {
    let a = r.accuracy.as_ref().unwrap();
    assert!(a.frames > 100, "{motion}: only {} frames scored", a.frames);
    assert!(
        a.mpjpe_mm <= mpjpe,
        "{motion}: MPJPE {:.1} mm > {mpjpe}",
        a.mpjpe_mm
    );
    assert!(a.p95_mm <= p95, "{motion}: p95 {:.1} mm > {p95}", a.p95_mm);
    // The lost frames' runs are the lost frames, each counted once.
    let in_spans: u64 = a
        .lost_spans
        .iter()
        .map(|s| s.last_pulse - s.first_pulse + 1)
        .sum();
    assert_eq!(
        in_spans, a.lost_frames as u64,
        "{motion}: {:?}",
        a.lost_spans
    );
    assert!(
        a.lost_frames <= max_lost,
        "{motion}: {} frames with a joint over 150 mm off, at {:?}",
        a.lost_frames,
        a.lost_spans
    );
    // Table I: both predictors were measured on every tracked frameset.
    assert!(
        r.prediction.gm11.mean > 0.0 && r.prediction.gm11.mean < 0.05,
        "{motion}: GM(1,1) relative error {}",
        r.prediction.gm11.mean
    );
    assert!(
        r.prediction.constant_velocity.mean > 0.0 && r.prediction.constant_velocity.mean < 0.05
    );
    assert_eq!(
        r.prediction.gm11.per_joint.len(),
        6,
        "{motion}: the six joints of Table I"
    );
}

#[test]
fn walking_is_tracked_on_paper16() {
    let r = run("paper16.toml", "builtin:walk", 200);
    assert_floors(&r, "builtin:walk", 30.0, 60.0, 0);
}

#[test]
fn jumping_jacks_are_tracked_on_paper16() {
    let r = run("paper16.toml", "builtin:jacks", 200);
    assert_floors(&r, "builtin:jacks", 20.0, 40.0, 0);
}

#[test]
fn fast_arm_swings_are_tracked_on_paper16() {
    let r = run("paper16.toml", "builtin:arms", 300);
    assert_floors(&r, "builtin:arms", 20.0, 45.0, 0);
}

/// The measured body profile saves and loads unchanged, and a damaged
/// profile file is refused with its name and the bad value.
#[test]
fn body_profile_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let r = run("paper16.toml", "builtin:tpose", 60);
    let p = r.profile.expect("the T-pose was measured");
    let path = dir.path().join("actor.json");
    p.save(&path).unwrap();
    let q = voxcap::body::BodyProfile::load(&path).unwrap();
    assert_eq!(
        serde_json::to_value(&p).unwrap(),
        serde_json::to_value(&q).unwrap()
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["head_radius"] = serde_json::json!(-3.0);
    std::fs::write(&path, v.to_string()).unwrap();
    let e = voxcap::body::BodyProfile::load(&path).unwrap_err();
    assert!(e.contains("actor.json") && e.contains("head"), "{e}");
}

/// Replay is deterministic: reconstruction runs on its own thread a frameset
/// ahead of the tracker, and two `--fast` replays of one session still give
/// the same poses, field for field (all but the wall-clock latency).
#[test]
fn fast_replay_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let rig =
        Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rigs/lab8.toml")).unwrap();
    let mut cfg = Config::embedded();
    cfg.volume.voxel_mm = 10.0;
    let s = dir.path().join("s");
    common::render(&rig, "builtin:jacks", 60, cfg.volume, &s);
    let poses = |name: &str| -> Vec<String> {
        let out = dir.path().join(name);
        let opts = ReplayOptions {
            fast: true,
            poses: Some(out.clone()),
            ..Default::default()
        };
        replay(&s, &cfg, &opts).unwrap();
        std::fs::read_to_string(&out)
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("latency_ms");
                v.to_string()
            })
            .collect()
    };
    let (a, b) = (poses("a.jsonl"), poses("b.jsonl"));
    assert!(a.len() > 30, "{} poses", a.len());
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x, y, "pose {k} differs between two replays");
    }
}

/// The angle between two unit directions, degrees.
fn angle_deg(a: glam::DVec3, b: glam::DVec3) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// A walk rendered through paper16 into `dir`, and a reconstructor that
/// carves its framesets.
struct CarvedWalk {
    reader: voxcap_core::session::SessionReader,
    truth: Vec<voxcap_core::session::TruthRecord>,
    rec: voxcap::reconstruct::Reconstructor,
    scratch: Vec<u8>,
    bufs: Vec<Vec<u8>>,
}

impl CarvedWalk {
    fn render(dir: &Path, frames: usize) -> (Config, CarvedWalk) {
        use voxcap::reconstruct::{Reconstructor, background_from_session};
        let rig =
            Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rigs/paper16.toml"))
                .unwrap();
        let cfg = Config::embedded();
        let s = dir.join("s");
        common::render(&rig, "builtin:walk", frames, cfg.volume, &s);
        let reader = voxcap_core::session::SessionReader::open(&s).unwrap();
        let bg = background_from_session(&reader, &cfg.raw.silhouette).unwrap();
        let rec =
            Reconstructor::new(&rig, &cfg.volume, &cfg.raw.silhouette, &cfg.raw.carve, bg).unwrap();
        let bufs = vec![Vec::new(); rig.cameras.len()];
        let truth = reader.read_truth().unwrap();
        let walk = CarvedWalk {
            reader,
            truth,
            rec,
            scratch: Vec::new(),
            bufs,
        };
        (cfg, walk)
    }

    /// [`Self::render`], and a tracker started on the first frameset (the
    /// T-pose) with the embedded config's settings.
    fn tracked(
        dir: &Path,
        frames: usize,
    ) -> (
        voxcap::track::TrackParams,
        CarvedWalk,
        voxcap::track::Tracker,
    ) {
        let (cfg, mut walk) = Self::render(dir, frames);
        let params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
        let tracker = walk.start(&cfg, &params);
        (params, walk, tracker)
    }

    /// A tracker with `params` started on the first frameset (the T-pose).
    fn start(
        &mut self,
        cfg: &Config,
        params: &voxcap::track::TrackParams,
    ) -> voxcap::track::Tracker {
        let first = self.first();
        voxcap::pipeline::start_tracker(self.carve(first), cfg.volume.voxel_mm, None, params)
            .expect("the T-pose starts the tracker")
    }

    /// [`Self::render`], and a [`voxcap::pipeline::Tracking`] (releasing
    /// after `release_after` empty framesets) started on the first frameset.
    fn started(
        dir: &Path,
        frames: usize,
        release_after: u32,
    ) -> (CarvedWalk, voxcap::pipeline::Tracking) {
        let (cfg, mut walk) = Self::render(dir, frames);
        let params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
        let mut tracking =
            voxcap::pipeline::Tracking::new(cfg.volume.voxel_mm, None, params, release_after);
        let first = walk.first();
        assert!(matches!(
            tracking.step(walk.carve(first)).0,
            voxcap::pipeline::Step::Started
        ));
        (walk, tracking)
    }

    /// The first frameset after the empty room.
    fn first(&self) -> usize {
        self.reader.manifest().background_framesets as usize
    }

    /// The true joints of frameset `i`.
    fn truth(&self, i: usize) -> voxcap_core::skeleton::JointPositions {
        let pulse = self.reader.frameset(i).pulse;
        self.truth.iter().find(|t| t.pulse == pulse).unwrap().joints
    }

    /// Carves frameset `i` with the top 60 % of every image replaced by the
    /// empty room's (the session's first frameset): what is left of the
    /// person is the legs below about 560 mm.
    fn carve_lower_part(&mut self, i: usize) -> &voxcap::carve::Hull {
        let mut room = Vec::new();
        for (c, b) in self.bufs.iter_mut().enumerate() {
            self.reader
                .read_frame(i, c as u16, &mut self.scratch, b)
                .unwrap();
            self.reader
                .read_frame(0, c as u16, &mut self.scratch, &mut room)
                .unwrap();
            let cut = b.len() * 6 / 10;
            b[..cut].copy_from_slice(&room[..cut]);
        }
        let frames: Vec<Option<&[u8]>> = self.bufs.iter().map(|b| Some(b.as_slice())).collect();
        self.rec.process(&frames).unwrap()
    }

    /// Carves frameset `i`.
    fn carve(&mut self, i: usize) -> &voxcap::carve::Hull {
        for (c, b) in self.bufs.iter_mut().enumerate() {
            self.reader
                .read_frame(i, c as u16, &mut self.scratch, b)
                .unwrap();
        }
        let frames: Vec<Option<&[u8]>> = self.bufs.iter().map(|b| Some(b.as_slice())).collect();
        self.rec.process(&frames).unwrap()
    }
}

/// A fit that has drifted off the person (here: put 400 mm beside them, as
/// after a long loss) is tried again from the middle of the hull, and that
/// second fit is taken because it explains the voxels.
#[test]
fn a_fit_beside_the_person_is_relocated_onto_them() {
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    // 120 framesets: from a render of 40–60 the T-pose gives a torso 50–70 mm
    // too long (the profile the 300-frameset walk gets is within 1 mm), and
    // with the torso held to the head that error shows in the root.
    let (cfg, mut walk) = CarvedWalk::render(dir.path(), 120);
    let params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
    let mut tracker = None;
    let first = walk.first();
    for i in first..walk.reader.len() {
        let true_root = walk.truth(i).get(Joint::Root);
        let hull = walk.carve(i);
        let Some(t) = tracker.as_mut() else {
            tracker = voxcap::pipeline::start_tracker(hull, cfg.volume.voxel_mm, None, &params);
            continue;
        };
        if i == first + 25 {
            let mut off = *t.state();
            off.root.x += 400.0;
            t.reset(off);
            let out = t.track(hull);
            let err = (out.joints.get(Joint::Root) - true_root).length();
            assert_eq!(t.relocations, 1, "the displaced fit was tried again");
            assert!(
                err < 60.0,
                "root {err:.0} mm from the truth after relocation"
            );
            return;
        }
        t.track(hull);
    }
    panic!("the session ended before the displacement");
}

/// The torso cylinder, placed on the true pose, explains the most voxels
/// near the true height: it stops short of the breast, where the neck's
/// surface (inside the torso's core) begins. Reaching the breast, its best
/// height is well below the truth, which pulled the whole fitted body low.
#[test]
fn the_torso_fits_best_at_its_true_height() {
    use voxcap::body::{Cylinder, State};
    let dir = tempfile::tempdir().unwrap();
    // 120 framesets, for a T-pose long enough to measure the torso (see
    // the relocation test).
    let (params, mut walk, mut tracker) = CarvedWalk::tracked(dir.path(), 120);
    let first = walk.first();
    let untrimmed = voxcap::track::TrackParams {
        torso_top_trim: 0.0,
        ..params.clone()
    };
    let mut reaching =
        voxcap::track::Tracker::new(tracker.profile().clone(), *tracker.state(), untrimmed);
    let dz: Vec<f64> = (-12..=12).map(|k| k as f64 * 4.0).collect();
    let best = |rows: &[[f64; 13]]| {
        let k = (0..rows.len())
            .max_by(|&a, &b| {
                rows[a][Cylinder::Torso.index()].total_cmp(&rows[b][Cylinder::Torso.index()])
            })
            .unwrap();
        dz[k]
    };
    let (mut trimmed, mut full) = (Vec::new(), Vec::new());
    for i in (first + 5..first + 120).step_by(15) {
        let truth = State::from_positions(&walk.truth(i));
        let hull = walk.carve(i);
        trimmed.push(best(&tracker.root_profile(hull, &truth, &dz)));
        full.push(best(&reaching.root_profile(hull, &truth, &dz)));
    }
    eprintln!("best torso height offsets, mm: trimmed {trimmed:?}, reaching the breast {full:?}");
    for (t, f) in trimmed.iter().zip(&full) {
        assert!(
            t.abs() <= 12.0,
            "the trimmed torso fits best {t} mm off the truth"
        );
        assert!(
            *f <= -16.0,
            "the torso reaching the breast fits best {f} mm off"
        );
    }
}

/// The hull holds the body, so every true bone's axis lies inside its
/// occupied voxels, while a bone held out into the empty room does not:
/// the evidence [`TrackParams::axis_outside_weight`] penalises.
///
/// [`TrackParams::axis_outside_weight`]: voxcap::track::TrackParams::axis_outside_weight
#[test]
fn true_bone_axes_lie_inside_the_hull() {
    use voxcap::body::Cylinder;
    use voxcap::track::axis_outside;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    // Past the opening T-pose: the arms are down.
    let (_, mut walk) = CarvedWalk::render(dir.path(), 40);
    let i = walk.first() + 38;
    let joints = walk.truth(i);
    let hull = walk.carve(i);
    let mut worst = 0.0f64;
    for c in Cylinder::ALL {
        let (a, b) = (joints.get(c.parent()), joints.get(c.child()));
        let out = axis_outside(hull, 1.0, a, (b - a).normalize(), (b - a).length());
        worst = worst.max(out);
    }
    assert!(
        worst <= 0.1,
        "a true bone axis is {worst:.2} outside the hull"
    );
    // The right arm held straight out sideways, the left straight forward,
    // a neck straight up from the head (all into the empty room).
    let spine = (joints.get(Joint::Breast) - joints.get(Joint::Root)).normalize();
    let side = (joints.get(Joint::RShoulder) - joints.get(Joint::LShoulder)).normalize();
    let fwd = side.cross(spine);
    for (start, d, len) in [
        (joints.get(Joint::RShoulder), side, 500.0),
        (joints.get(Joint::LShoulder), -fwd, 500.0),
        (joints.get(Joint::Head), spine, 400.0),
    ] {
        let out = axis_outside(hull, 1.0, start, d, len);
        assert!(
            out >= 0.5,
            "a bone into the empty room is only {out:.2} outside"
        );
        assert_eq!(
            axis_outside(hull, 0.0, start, d, len),
            0.0,
            "weight 0 is off"
        );
    }
}

/// The true head's ball lies inside the hull's occupied voxels, while a
/// head where a neck folded 80° from the spine would put it (forward off
/// the chest, or sideways onto a shoulder) lies largely outside: the
/// evidence [`TrackParams::neck_head_solid_weight`] penalises.
///
/// [`TrackParams::neck_head_solid_weight`]: voxcap::track::TrackParams::neck_head_solid_weight
#[test]
fn the_true_head_is_solid_and_a_folded_necks_head_is_not() {
    use voxcap::track::ball_outside;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (_, mut walk) = CarvedWalk::render(dir.path(), 40);
    let first = walk.first();
    for i in [first + 5, first + 20, first + 38] {
        let joints = walk.truth(i);
        let hull = walk.carve(i);
        let head = joints.get(Joint::Head);
        // The rendered head is an ellipsoid of semi-axes 78, 96 and 112 mm;
        // the T-pose measures its ball at about 100 mm.
        let r = 100.0;
        let inside = ball_outside(hull, 1.0, head, r);
        assert!(
            inside <= 0.1,
            "frameset {i}: the true head is {inside:.2} outside"
        );
        let breast = joints.get(Joint::Breast);
        let spine = (breast - joints.get(Joint::Root)).normalize();
        let side = (joints.get(Joint::LShoulder) - joints.get(Joint::RShoulder)).normalize();
        let fwd = spine.cross(side);
        let reach = (head - breast).length();
        let (c80, s80) = (80f64.to_radians().cos(), 80f64.to_radians().sin());
        for (what, across) in [
            ("forward", fwd),
            ("sideways", side),
            ("to the other side", -side),
        ] {
            let folded = breast + (spine * c80 + across * s80) * reach;
            let out = ball_outside(hull, 1.0, folded, r);
            eprintln!("frameset {i}: head folded {what}: {out:.2} outside (true head {inside:.2})");
            // Measured: forward 1.00, onto a shoulder 0.33–0.40 (5–6 of
            // the 15 samples, those above the shoulder).
            assert!(
                out >= 0.25,
                "frameset {i}: a head folded {what} is only {out:.2} outside"
            );
            assert_eq!(ball_outside(hull, 0.0, folded, r), 0.0, "weight 0 is off");
        }
    }
}

/// A shoulder turned 10° off the truth (up, down, or either way about the
/// spine), its arm aimed at the true elbow and hand as an arm fit would aim
/// it, is brought back by the shoulder's refinement, from what the upper
/// arm's and forearm's voxels say. The turn about the spine (forward and
/// back, as the arm swings) is always undone; up and down the arm's
/// evidence is weaker: measured (arm cores at `arm_core_penalty` 0.5),
/// every start 10° down comes back (to 3–9 mm), but 9 of the 18 others
/// end 19–35 mm off, up or down (an upper arm hanging straight fits
/// nearly as well from a raised shoulder).
#[test]
fn a_shoulder_turned_off_its_arm_is_turned_back() {
    use glam::DQuat;
    use voxcap::body::State;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    // 120 framesets, for a T-pose long enough to measure the body (see the
    // relocation test).
    let (_, mut walk, mut tracker) = CarvedWalk::tracked(dir.path(), 120);
    let first = walk.first();
    let lengths = tracker.profile().lengths;
    let (mut before_sum, mut after_sum, mut n) = (0.0, 0.0, 0);
    for i in [first + 60, first + 80, first + 100] {
        let truth = walk.truth(i);
        let hull = walk.carve(i);
        // The truth through the model's bone lengths.
        let exact = State::from_positions(&truth);
        let pos = exact.positions(&lengths);
        let (bp, spine) = (pos.get(Joint::Breast), exact.dir(Joint::Breast));
        for (sh, el, ha, cu, cf) in voxcap::track::ARMS {
            let sd = exact.dir(sh);
            // A positive turn about `lift` lowers the shoulder.
            let lift = spine.cross(sd).normalize();
            // Where a turn about the spine moves the shoulder.
            let about_spine = lift;
            let a = 10f64.to_radians();
            for (what, q) in [
                ("down", DQuat::from_axis_angle(lift, a)),
                ("up", DQuat::from_axis_angle(lift, -a)),
                ("about the spine", DQuat::from_axis_angle(spine, a)),
                ("back about the spine", DQuat::from_axis_angle(spine, -a)),
            ] {
                let mut s = exact;
                let d = q * sd;
                s.set_dir(sh, d);
                let sp = bp + d * lengths.get(sh);
                let u = (pos.get(el) - sp).normalize();
                s.set_dir(el, u);
                let ep = sp + u * lengths.get(el);
                s.set_dir(ha, (pos.get(ha) - ep).normalize());
                let before = (sp - pos.get(sh)).length();
                let (d2, ..) = tracker
                    .refine_shoulder(hull, &s, (sh, el, ha), (cu, cf), None)
                    .expect("the refinement is on by default");
                let after = (bp + d2 * lengths.get(sh) - pos.get(sh)).length();
                let turn = d2.dot(about_spine).asin().to_degrees();
                eprintln!(
                    "frameset {i}, {sh:?} turned {what}: {before:.1} -> {after:.1} mm, {turn:.1}° about the spine"
                );
                assert!(
                    turn.abs() <= 4.5,
                    "frameset {i}: {sh:?} turned {what} ends {turn:.1}° about the spine"
                );
                (before_sum, after_sum, n) = (before_sum + before, after_sum + after, n + 1);
            }
        }
    }
    let (before, after) = (before_sum / n as f64, after_sum / n as f64);
    eprintln!("mean shoulder error {before:.1} -> {after:.1} mm over {n} starts");
    // Measured: 30.1 -> 14.4 mm (16.3 with the arms' cores at the torso's weight, 2).
    assert!(
        after < 0.65 * before,
        "the shoulders end {after:.1} mm off on average, from {before:.1}"
    );
}

/// A leg's chain is re-acquired from the voxels its own searches claimed:
/// the re-acquisition weighs down only the other limbs' claims. With the
/// shank as fitted 10° or 90° off the truth (the thigh true), the true
/// thigh and shank are found again. (When the chain's own claims were
/// weighed down too, the true chain scored 4 259–4 610 against a usual
/// 8 007–8 187 with the shank 10° off, under the 55 % a re-acquisition
/// asks for, and two of these six legs stayed lost; in CMU 131_01 seed 1
/// the right shank stayed lost at pulse 242, 554 mm off.)
#[test]
fn a_legs_chain_is_reacquired_from_its_own_claimed_voxels() {
    use glam::DQuat;
    use voxcap::body::State;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (_, mut walk, mut tracker) = CarvedWalk::tracked(dir.path(), 120);
    let first = walk.first();
    let mut worst: f64 = 0.0;
    let mut tracked = first;
    for i in [first + 60, first + 80, first + 100] {
        // The limbs' recent evidence, which a re-acquisition is measured
        // by, and their fit the frameset before, near which it looks.
        for k in tracked + 1..i {
            tracker.track(walk.carve(k));
        }
        tracked = i - 1;
        let truth = walk.truth(i);
        let hull = walk.carve(i);
        let exact = State::from_positions(&truth);
        let across = (truth.get(Joint::LHip) - truth.get(Joint::RHip)).normalize();
        for (right, hip, knee, ankle) in [
            (true, Joint::RHip, Joint::RKnee, Joint::RAnkle),
            (false, Joint::LHip, Joint::LKnee, Joint::LAnkle),
        ] {
            for deg in [10f64, 90.0] {
                // The shank swung forward about the hips' axis.
                let mut bad = exact;
                let q = DQuat::from_axis_angle(across, -deg.to_radians());
                bad.set_dir(ankle, q * exact.dir(ankle));
                let (u, w) = tracker.reacquire_leg(hull, &bad, right).unwrap_or_else(|| {
                    panic!("frameset {i}: the {hip:?} leg's shank {deg}° off stays lost")
                });
                let (thigh, shank) = (
                    angle_deg(u, exact.dir(knee)),
                    angle_deg(w, exact.dir(ankle)),
                );
                eprintln!(
                    "frameset {i}, {hip:?}, shank {deg}° off: thigh {thigh:.1}°, shank {shank:.1}° off the truth"
                );
                worst = worst.max(thigh).max(shank);
            }
        }
    }
    // Measured: at most 2.1°.
    assert!(
        worst <= 10.0,
        "a re-acquired bone ends {worst:.1}° off the truth"
    );
}

/// A part fitted well the frameset before is re-acquired only near where
/// it was (`TrackParams::max_jump_deg`, 50°: no bone turns that far in a
/// frameset), and one that fitted poorly is sought all round. Here the
/// walk's right arm is put pointing up along the spine (167° off the
/// truth) while its recent searches scored well: in the next frameset the
/// arm's searches find next to nothing there, and its all-round search
/// looks only within 50° of that direction. That frameset's poor scores
/// free it, and in the one after it is found hanging where it is. With the
/// limit off the first all-round search already finds it.
#[test]
fn an_arm_that_fitted_well_is_reacquired_near_it_and_one_that_did_not_anywhere() {
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (cfg, mut walk) = CarvedWalk::render(dir.path(), 120);
    let first = walk.first();
    let at = first + 60;
    let mut runs = Vec::new();
    for max_jump_deg in [50.0, 0.0] {
        let mut params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
        params.max_jump_deg = max_jump_deg;
        // The walk's arm scores 60–85 % of its median here.
        params.jump_good_fraction = 0.5;
        let mut tracker = walk.start(&cfg, &params);
        for i in first + 1..at {
            tracker.track(walk.carve(i));
        }
        let mut moved = *tracker.state();
        let up = moved.dir(Joint::Breast);
        moved.set_dir(Joint::RElbow, up);
        moved.set_dir(Joint::RHand, up);
        tracker.reset(moved);
        let mut run = Vec::new();
        for i in [at, at + 1] {
            let truth = walk.truth(i);
            let true_upper = (truth.get(Joint::RElbow) - truth.get(Joint::RShoulder)).normalize();
            let out = tracker.track(walk.carve(i));
            let upper = out.state.dir(Joint::RElbow);
            run.push((angle_deg(upper, up), angle_deg(upper, true_upper)));
        }
        eprintln!("max_jump_deg {max_jump_deg}: (off where it was put, off the truth) {run:.1?}");
        runs.push(run);
    }
    let (held, free) = (&runs[0], &runs[1]);
    // Measured: held 27.5° from where it was put (167° off the truth),
    // then 5.2° off the truth; with the limit off 4.9° off it at once.
    assert!(held[0].0 <= 50.0, "held: {held:.1?}");
    assert!(held[0].1 >= 90.0, "held: {held:.1?}");
    assert!(held[1].1 <= 15.0, "freed: {held:.1?}");
    assert!(free[0].1 <= 15.0, "limit off: {free:.1?}");
}

/// The limb gather (`gather_capsule`, 16 lanes where the CPU has AVX-512,
/// 8 with AVX2) keeps the points, weights and indices the closure form
/// keeps, in the same order, on a real carved hull: capsules of every tilt,
/// with and without the torso exclusion, every point and every third; and
/// balls (`gather_ball`).
#[test]
fn the_capsule_gather_equals_the_closure_gather() {
    use glam::Vec3;
    use voxcap::track::fitness::{Capsule, LocalPoints, Section};
    let dir = tempfile::tempdir().unwrap();
    let (_, mut walk) = CarvedWalk::render(dir.path(), 2);
    let hull = walk.carve(walk.first()).clone();
    let n = hull.surface_count();
    assert!(n > 10_000, "a person's hull: {n} surface voxels");
    let mut rng = voxcap_core::rng::Rng::new(3);
    let claims: Vec<u8> = (0..n).map(|_| (rng.next_f64() < 0.3) as u8).collect();
    let (mut fast, mut slow) = (LocalPoints::default(), LocalPoints::default());
    let mut kept = 0;
    for k in 0..60 {
        let a = hull.surface_mm[rng.below(n as u64) as usize];
        let dir = Vec3::new(
            rng.normal() as f32,
            rng.normal() as f32,
            rng.normal() as f32,
        )
        .normalize();
        let b = a + dir * rng.range(0.0, 500.0) as f32;
        let lim = rng.range(20.0, 160.0) as f32;
        let seg = b - a;
        // An elliptic torso, tilted, on every other capsule.
        let torso = (k % 2 == 0).then(|| {
            let axis = Vec3::new(0.1, -0.2, 1.0).normalize();
            let across = axis.cross(Vec3::X).normalize();
            let depth = axis.cross(across);
            Section {
                start: a - axis * 200.0,
                axis,
                across: across / 160.0,
                depth: depth / 105.0,
            }
        });
        let cap = Capsule {
            a,
            seg,
            inv_len2: 1.0 / seg.length_squared().max(1e-9),
            lim2: lim * lim,
            torso,
        };
        let centre = (a + b) * 0.5;
        let radius = seg.length() * 0.5 + lim;
        let stride = if k % 3 == 0 { 3 } else { 1 };
        let claims = if k % 5 == 4 { &[][..] } else { &claims[..] };
        fast.gather_capsule(
            &hull,
            centre,
            radius,
            (a, b, lim + 1.0),
            stride,
            claims,
            0.25,
            cap,
        );
        slow.gather_weighted(
            &hull,
            centre,
            radius,
            (a, b, lim + 1.0),
            stride,
            claims,
            0.25,
            |p: Vec3| {
                let q = p - cap.a;
                let t = (q.dot(cap.seg) * cap.inv_len2).clamp(0.0, 1.0);
                let far = (q - cap.seg * t).length_squared() > cap.lim2;
                far | cap.torso.is_some_and(|t| t.contains(p))
            },
        );
        assert_eq!(fast, slow, "capsule {k}");
        kept += fast.len();
        // A ball (the capsule gather with nothing excluded), as `gather` keeps it.
        let r = lim * 2.0;
        fast.gather_ball(&hull, a, r);
        slow.gather(&hull, a, r, |_| false);
        assert_eq!(fast, slow, "ball {k}");
        kept += fast.len();
    }
    assert!(kept > 10_000, "the capsules held points: {kept}");
}

/// A fit turned half round about the spine (facing backwards, as after a
/// turn the tracker overshot) has its feet pointing backwards from its
/// pelvis; after two such framesets the tracker tries the fit turned back,
/// and takes it. With the check off the turned fit stays turned, so the
/// test sees the check's effect, not the searches'.
#[test]
fn a_fit_facing_backwards_is_turned_round() {
    use glam::DQuat;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (cfg, mut walk) = CarvedWalk::render(dir.path(), 45);
    let first = walk.first();
    let mut facing = Vec::new();
    for flip_after in [2, 0] {
        let mut params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
        params.flip_after = flip_after;
        let mut tracker = None;
        for i in first..walk.reader.len() {
            let hull = walk.carve(i);
            let Some(t) = tracker.as_mut() else {
                tracker = voxcap::pipeline::start_tracker(hull, cfg.volume.voxel_mm, None, &params);
                continue;
            };
            if i == first + 25 {
                let s = *t.state();
                let q = DQuat::from_axis_angle(s.dir(Joint::Breast), std::f64::consts::PI);
                let mut turned = s;
                for j in Joint::ALL.into_iter().skip(2) {
                    turned.set_dir(j, q * s.dir(j));
                }
                t.reset(turned);
            }
            let out = t.track(hull);
            if i == first + 32 {
                let tj = walk.truth(i);
                let hips = |j: &voxcap_core::skeleton::JointPositions| {
                    (j.get(Joint::LHip) - j.get(Joint::RHip)).normalize()
                };
                facing.push((hips(&out.joints).dot(hips(&tj)), t.flips));
                break;
            }
        }
    }
    let (with, flips) = facing[0];
    assert_eq!(flips, 1, "the turned fit was turned back once");
    assert!(
        with > 0.9,
        "hips {with:.2} (cos) from the truth's after the turn back"
    );
    let (without, flips) = facing[1];
    assert_eq!(flips, 0);
    assert!(
        without < 0.0,
        "without the check the fit stays turned (cos {without:.2})"
    );
}

/// The head search finds the head sphere from a guess 45 mm off: the ball
/// whose shell holds the head's surface voxels, on a real carved frameset.
#[test]
fn the_head_is_found_from_a_guess_beside_it() {
    use glam::DVec3;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (cfg, mut walk) = CarvedWalk::render(dir.path(), 40);
    let params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
    let first = walk.first();
    let hull = walk.carve(first).clone();
    let mut t = voxcap::pipeline::start_tracker(&hull, cfg.volume.voxel_mm, None, &params)
        .expect("initialised from the T-pose");
    let i = first + 30;
    let head = walk.truth(i).get(Joint::Head);
    let hull = walk.carve(i);
    let r = t.profile().head_radius + cfg.volume.voxel_mm;
    for off in [
        DVec3::new(30.0, -25.0, 25.0),
        DVec3::new(-35.0, 20.0, -20.0),
        DVec3::new(0.0, 0.0, -45.0),
    ] {
        let found = t.find_head(hull, head + off, r, 64.0);
        let err = (found - head).length();
        assert!(
            err < 15.0,
            "head found {err:.0} mm from the truth from {off}"
        );
    }
}

/// No true bone passes through the torso (its section shrunk to 0.75, as
/// [`TrackParams::torso_pierce_fraction`] has it), while a forearm folded
/// from the elbow into the chest does: the evidence
/// [`TrackParams::torso_pierce_weight`] penalises.
///
/// [`TrackParams::torso_pierce_fraction`]: voxcap::track::TrackParams::torso_pierce_fraction
/// [`TrackParams::torso_pierce_weight`]: voxcap::track::TrackParams::torso_pierce_weight
#[test]
fn no_true_bone_passes_through_the_torso() {
    use voxcap::body::Cylinder;
    use voxcap::track::axis_inside;
    use voxcap::track::fitness::Section;
    use voxcap_core::skeleton::Joint;
    let dir = tempfile::tempdir().unwrap();
    let (cfg, mut walk) = CarvedWalk::render(dir.path(), 120);
    let params = voxcap::replay::track_params(&cfg, cfg.volume.voxel_mm);
    let first = walk.first();
    let t = walk.start(&cfg, &params);
    let r = t.profile().radius(Cylinder::Torso);
    let f = params.torso_pierce_fraction;
    let mut checked = 0;
    for i in (first + 30..walk.reader.len()).step_by(15) {
        let j = walk.truth(i);
        let (root, breast) = (j.get(Joint::Root), j.get(Joint::Breast));
        let spine = (breast - root).normalize();
        let lateral = j.get(Joint::LShoulder) - j.get(Joint::RShoulder);
        let across = (lateral - spine * lateral.dot(spine)).normalize();
        let section = Section {
            start: root.as_vec3(),
            axis: spine.as_vec3(),
            across: (across / r).as_vec3(),
            depth: (spine.cross(across) / r).as_vec3(),
        };
        for c in Cylinder::ALL
            .into_iter()
            .filter(|c| !matches!(c, Cylinder::Torso | Cylinder::Neck))
        {
            let (a, b) = (j.get(c.parent()), j.get(c.child()));
            let inside = axis_inside(&section, f, 1.0, a, (b - a).normalize(), (b - a).length());
            assert!(
                inside <= 0.1,
                "true {} {inside:.2} inside the torso at {i}",
                c.name()
            );
        }
        // Each forearm folded from its elbow to the middle of the chest,
        // once the arms hang (the render opens with a T-pose).
        for (sh, el, ha) in [
            (Joint::LShoulder, Joint::LElbow, Joint::LHand),
            (Joint::RShoulder, Joint::RElbow, Joint::RHand),
        ] {
            let e = j.get(el);
            if j.get(sh).z - e.z < 150.0 {
                continue;
            }
            let chest = root + (breast - root) * 0.6;
            let len = (j.get(ha) - e).length();
            let inside = axis_inside(&section, f, 1.0, e, (chest - e).normalize(), len);
            assert!(
                inside >= 0.3,
                "a folded forearm only {inside:.2} inside at {i}"
            );
            assert_eq!(
                axis_inside(&section, f, 0.0, e, (chest - e).normalize(), len),
                0.0
            );
        }
        checked += 1;
    }
    assert!(checked >= 6, "only {checked} folded forearms checked");
}

/// The room empties (the person walked out): after the release time the
/// track ends, and the next T-pose starts a new one that tracks the person.
#[test]
fn an_empty_room_ends_the_track_and_the_next_t_pose_starts_another() {
    use voxcap::pipeline::Step;
    let dir = tempfile::tempdir().unwrap();
    let (mut walk, mut tracking) = CarvedWalk::started(dir.path(), 40, 3);
    let first = walk.first();
    for i in first + 1..first + 6 {
        assert!(matches!(tracking.step(walk.carve(i)).0, Step::Tracked(_)));
    }
    // The first track's searches stay in the totals after its release
    // (five limb recoveries stand for them here; the T-pose needs none).
    tracking.tracker.as_mut().unwrap().recoveries += 5;
    let first_track = tracking.recoveries();
    assert!(first_track.limbs >= 5);
    let empty = voxcap::carve::Hull::default();
    let steps: Vec<&str> = (0..3)
        .map(|_| match tracking.step(&empty).0 {
            Step::Empty => "empty",
            Step::Released => "released",
            _ => "other",
        })
        .collect();
    assert_eq!(steps, ["empty", "empty", "released"]);
    assert!(tracking.tracker.is_none());
    assert_eq!(tracking.recoveries(), first_track);
    // Still in the T-pose (it is held for the first second).
    assert!(matches!(
        tracking.step(walk.carve(first + 6)).0,
        Step::Started
    ));
    assert_eq!((tracking.starts, tracking.releases), (2, 1));
    assert_eq!(tracking.empty_framesets, 3);
    let i = first + 7;
    let truth = walk.truth(i);
    let Step::Tracked(out) = tracking.step(walk.carve(i)).0 else {
        panic!("the second track did not track");
    };
    let mpjpe = voxcap::evaluate::AccuracyMeter::default().add(0, &out.joints, &truth);
    assert!(mpjpe < 40.0, "second track {mpjpe:.1} mm from the truth");
    let second = tracking.tracker.as_ref().unwrap();
    let total = tracking.recoveries();
    assert_eq!(total.limbs, first_track.limbs + second.recoveries);
    assert_eq!(total.chains, first_track.chains + second.chain_recoveries);
}

/// A fit that stays collapsed (here: the top 60 % of every view is the
/// empty room for 12 framesets, so the hull is the legs below the knees)
/// is restarted from the next hull that shows a T-pose, keeping the profile.
#[test]
fn a_collapsed_fit_is_restarted_from_a_t_pose() {
    use voxcap::pipeline::{REANCHOR_AFTER_LOST, Step};
    let dir = tempfile::tempdir().unwrap();
    let (mut walk, mut tracking) = CarvedWalk::started(dir.path(), 40, 30);
    let first = walk.first();
    let profile = tracking.tracker.as_ref().unwrap().profile().clone();
    for i in first + 1..first + 12 {
        let Step::Tracked(out) = tracking.step(walk.carve(i)).0 else {
            panic!("frameset {i} not tracked");
        };
        assert!(!out.lost, "frameset {i} lost before the cut");
    }
    let mut lost = 0;
    for i in first + 12..first + 12 + REANCHOR_AFTER_LOST as usize + 2 {
        let Step::Tracked(out) = tracking.step(walk.carve_lower_part(i)).0 else {
            panic!("the legs alone are not an empty room");
        };
        lost += out.lost as u32;
    }
    assert!(
        tracking.tracker.as_ref().unwrap().lost_frames() >= REANCHOR_AFTER_LOST,
        "{lost} framesets of the legs alone were lost"
    );
    assert_eq!(tracking.reanchors, 0);
    let i = first + 26;
    let truth = walk.truth(i);
    let Step::Tracked(out) = tracking.step(walk.carve(i)).0 else {
        panic!("the whole person was not tracked");
    };
    assert_eq!(tracking.reanchors, 1, "the T-pose restarted the fit");
    assert_eq!(tracking.recoveries().reanchors, 1);
    assert!(!out.lost);
    assert_eq!(tracking.tracker.as_ref().unwrap().profile(), &profile);
    let mpjpe = voxcap::evaluate::AccuracyMeter::default().add(0, &out.joints, &truth);
    assert!(mpjpe < 40.0, "restarted fit {mpjpe:.1} mm from the truth");
}
