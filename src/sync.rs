//! The frame-sync barrier: bundles the frames of one trigger pulse from every
//! camera into a [`FrameSet`].
//!
//! **Triggered** ([`PulseBarrier`]): each frame is mapped to a pulse number.
//! The clock model (triggerbox or software pulser) gives the pulse whose
//! host time best explains the frame's arrival (less the camera's known
//! latency): the frame belongs to pulse `floor(x + 1/4)` where `x` is the
//! fractional pulse at its exposure, so it may arrive up to ¾ of a period
//! late or ¼ early. A camera's first frame after a start is anchored by its
//! counter instead when the camera delivered a frame before the start gap
//! (`across_gap`): no pulse fires in the gap, so the counter says how
//! many pulses came since, however late the host saw the frame; a camera
//! with no such frame holds its first [`HOLD_FIRST`] frames and takes the
//! lowest pulse they allow (a held frame that this puts before pulse 1
//! answered a trigger from before the start: stale, however late it came).
//! After that first frame the camera's own frame counter
//! decides (it is exact; host arrival times are not), checked against the
//! clock: when a frame comes earlier than its counter allows (the host sees
//! frames late, never early, so the anchor was late), when they disagree
//! and the camera's own exposure timestamps side with the clock (a skipped
//! trigger, once the camera's next frame is off by as much: cameras that
//! stamp frames with host time look the same in a host stall, and then the
//! frame keeps its counter's pulse), or when the two disagree by the same
//! amount on [`RESYNC_AFTER`] frames in a row, the camera is re-anchored on
//! the clock and the resync counted; a single frame the host
//! saw late keeps its counter's pulse. A camera whose counter puts
//! [`RESYNC_AFTER`] frames in a row on framesets already sent, while the
//! clock puts them later, is re-anchored on the clock even before the clock
//! is fitted (its anchor was early: in one CI run four of eight virtual
//! cameras had their frames dropped for all 81 framesets of the first
//! start, until the link's stall made them settle afresh). A camera that comes back after going
//! silent (or whose counter jumps far from the clock) *settles* first: it
//! rejoins framesets once [`RESYNC_AFTER`] frames in a row agree with one
//! anchor, and the frames before that are dropped and counted. A frameset goes out as soon as every live camera has
//! delivered, or when its deadline passes (missing cameras marked); a frame
//! for a pulse already sent is late and dropped (counted); a camera never
//! gives two frames to one frameset. Pulse numbers restart with each start
//! of the triggerbox; framesets carry a session pulse that keeps counting
//! across restarts (gaps show the restart).
//!
//! **Free-running** ([`FreeRunGrouper`]): cameras on their own clocks are
//! grouped by timestamp. Every camera's next frame joins the group if it
//! precedes the earliest second-in-line frame of all cameras by more than a
//! third of a period; a camera whose next frame is later than that dropped
//! one and sits the group out.

use crate::acquire::Frame;
use crate::trigger::clock::ClockFit;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};

/// Frames of one pulse.
pub struct FrameSet {
    /// Session pulse number (consecutive while the trigger runs).
    pub pulse: u64,
    /// Host time of the pulse, µs.
    pub t_us: u64,
    /// One slot per rig camera.
    pub frames: Vec<Option<Frame>>,
}

impl FrameSet {
    pub fn present(&self) -> usize {
        self.frames.iter().filter(|f| f.is_some()).count()
    }
    pub fn complete(&self) -> bool {
        self.present() == self.frames.len()
    }
}

/// What the barrier knows of the trigger clock.
#[derive(Clone, Copy, Debug, Default)]
pub struct ClockView {
    /// Increments at every start of the pulses (numbering restarts).
    pub generation: u64,
    /// Host time of the start (`S1`), µs.
    pub started_us: u64,
    /// Host time the pulses stopped (`S0`, or the trigger link lost), µs;
    /// `None` while they run. A frame exposed after it answers no pulse of
    /// this generation.
    pub stopped_us: Option<u64>,
    /// Nominal period, µs.
    pub period_us: f64,
    pub fit: Option<ClockFit>,
}

impl ClockView {
    /// Host µs of pulse `p` of this generation.
    pub fn host_us_of(&self, p: f64) -> f64 {
        match self.fit {
            Some(f) if f.residual_rms_us < self.period_us / 8.0 => f.host_us_of(p),
            _ => self.started_us as f64 + p * self.period_us,
        }
    }
    /// Fractional pulse at host µs `t`.
    pub fn pulse_at(&self, t: f64) -> f64 {
        match self.fit {
            Some(f) if f.residual_rms_us < self.period_us / 8.0 => f.pulse_at(t),
            _ => (t - self.started_us as f64) / self.period_us,
        }
    }
    fn trusted(&self) -> bool {
        self.fit
            .is_some_and(|f| f.residual_rms_us < self.period_us / 8.0 && f.samples >= 5)
    }
}

/// Counters of the barrier.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SyncStats {
    pub framesets: u64,
    pub complete: u64,
    pub incomplete: u64,
    /// Frames for a pulse already sent.
    pub late_frames: u64,
    /// A second frame from one camera for one pulse.
    pub duplicate_frames: u64,
    /// Frames from before the current start of the pulses.
    pub stale_frames: u64,
    /// Cameras re-anchored because their counter disagreed with the clock.
    pub resyncs: u64,
    /// Per camera: framesets it was missing from.
    pub missing: Vec<u64>,
    /// Per camera: its frames that came after their frameset was sent
    /// (counted in `late_frames` too; each also left it missing there).
    pub late: Vec<u64>,
    /// Per camera: times it went silent and came back.
    pub readded: Vec<u64>,
    /// Frames dropped while a camera settled on a new anchor (after a reopen).
    pub settling_frames: u64,
}

struct CamState {
    /// (frame counter, pulse) of the anchor, in the current generation.
    anchor: Option<(u64, i64)>,
    /// Consecutive frames on which the clock put the frame `.0` pulses away
    /// from the counter's pulse (`.1` frames in a row).
    disagreement: (i64, u32),
    /// Consecutive frames whose counter put them on a frameset already sent
    /// while the clock put them later.
    late_run: u32,
    /// Settling on a new anchor: frames in a row that agreed so far.
    settling: Option<u32>,
    /// (counter, camera timestamp µs, pulse) of the last frame placed.
    last_placed: Option<(u64, i64, i64)>,
    last_arrival_us: u64,
    live: bool,
    latency_us: f64,
    /// The first frames of a generation, held until there are
    /// [`HOLD_FIRST`] of them to anchor on: (frame, the clock's pulse for it).
    held: Vec<(Frame, i64)>,
    /// Running floor of (arrival − camera timestamp), µs: a frame's transit
    /// above it is how late the host saw it.
    transit_floor: Option<f64>,
    /// A frame whose exposure timestamp says the camera skipped a trigger,
    /// waiting for the camera's next frame to tell a skip from a stall.
    doubt: Option<Doubt>,
    /// Counter of the camera's last frame, whatever became of it.
    last_counter: Option<u64>,
    /// Counter of the camera's last frame from before this generation's
    /// start (exposed before the start gap), until the camera is anchored.
    before_start: Option<u64>,
}

/// A frame the counter puts on `by_counter` and the clock (and the camera's
/// own timestamps) on `by_clock`. Either the camera missed a trigger (its
/// next frames stay off the counter) or the whole host stalled so the
/// frame was exposed late (fake and USB cameras stamp frames with host
/// time), and the next frame is back on its counter. Holding the frame for
/// one period tells the two apart.
struct Doubt {
    frame: Frame,
    by_counter: i64,
    by_clock: i64,
}

impl CamState {
    /// How late (µs) a frame with this transit (arrival − camera timestamp)
    /// was seen, against the camera's fastest recent frames. The floor rises
    /// by at most [`TRANSIT_RISE_US`] a frame, so it follows a drifting camera
    /// clock but not a burst of late frames.
    fn lateness(&mut self, transit: f64) -> f64 {
        let floor = match self.transit_floor {
            Some(f) if (transit - f).abs() < TRANSIT_RESET_US => (f + TRANSIT_RISE_US).min(transit),
            // The first frame, or a camera clock that started over.
            _ => transit,
        };
        self.transit_floor = Some(floor);
        transit - floor
    }
}

struct Pending {
    t_us: u64,
    frames: Vec<Option<Frame>>,
}

/// Consecutive frames the clock model must disagree with a camera's frame
/// counter, by the same number of pulses, before the camera is re-anchored.
pub const RESYNC_AFTER: u32 = 3;
/// A disagreement this large (in pulses) is no late frame but a counter that
/// started over (a camera reopened faster than it was declared silent): the
/// camera settles on a new anchor.
pub const REANCHOR_AT_ONCE: i64 = 4;
/// Frames of a camera held at the start of each generation to anchor its
/// counter: the host sees frames late, never early, so the frame whose clock
/// pulse is lowest (counting back by the counter) is the one on time.
pub const HOLD_FIRST: usize = 3;
/// A camera's first frame after the start gap is anchored by its counter
/// when it came less than this many pulses after the counter's pulse.
pub const GAP_MAX_LATE: f64 = 4.0;
/// See [`CamState::lateness`]: 20 µs a frame follows a camera clock
/// drifting up to 600 ppm from the host's at 30 Hz.
const TRANSIT_RISE_US: f64 = 20.0;
/// A transit jump this large is a camera clock that started over.
const TRANSIT_RESET_US: f64 = 1e6;

/// Settings of the triggered barrier.
#[derive(Clone, Debug)]
pub struct BarrierSettings {
    /// A frameset goes out incomplete this long after its pulse, µs.
    pub deadline_us: f64,
    /// A camera silent this long no longer holds framesets up, µs.
    pub live_timeout_us: u64,
    /// Per camera: delay from exposure to arrival, µs.
    pub latency_us: Vec<f64>,
}

/// The triggered barrier.
pub struct PulseBarrier {
    s: BarrierSettings,
    cams: Vec<CamState>,
    pending: BTreeMap<i64, Pending>,
    /// Last pulse sent, in the current generation.
    last_sent: i64,
    generation: u64,
    /// Session pulse of this generation's pulse 0.
    base: i64,
    /// Start of the first generation, µs (session pulse 0).
    first_start_us: Option<u64>,
    pub stats: SyncStats,
    logged_late: bool,
    /// Session pulse of the last frameset sent.
    last_session: i64,
    /// The clock as of the last frame (for placing held frames from `poll`).
    clock: Option<ClockView>,
}

impl PulseBarrier {
    pub fn new(cameras: usize, s: BarrierSettings) -> Self {
        let cams = (0..cameras)
            .map(|i| CamState {
                anchor: None,
                disagreement: (0, 0),
                late_run: 0,
                settling: None,
                last_placed: None,
                last_arrival_us: 0,
                live: true,
                latency_us: s.latency_us.get(i).copied().unwrap_or(0.0),
                held: Vec::new(),
                transit_floor: None,
                doubt: None,
                last_counter: None,
                before_start: None,
            })
            .collect();
        PulseBarrier {
            s,
            cams,
            pending: BTreeMap::new(),
            last_sent: 0,
            generation: 0,
            base: 0,
            first_start_us: None,
            stats: SyncStats {
                missing: vec![0; cameras],
                late: vec![0; cameras],
                readded: vec![0; cameras],
                ..Default::default()
            },
            logged_late: false,
            last_session: -1,
            clock: None,
        }
    }

    fn new_generation(&mut self, clock: &ClockView, out: &mut Vec<FrameSet>) {
        // Whatever waits from the previous generation goes out now.
        let keys: Vec<i64> = self.pending.keys().copied().collect();
        for k in keys {
            self.emit(k, out);
        }
        let first = *self.first_start_us.get_or_insert(clock.started_us);
        self.base = ((clock.started_us as f64 - first as f64) / clock.period_us).round() as i64;
        // The session never goes backwards, whatever the host clock says.
        let floor = self.base_floor();
        self.base = self.base.max(floor);
        self.generation = clock.generation;
        self.last_sent = 0;
        for c in &mut self.cams {
            c.anchor = None;
            c.settling = None;
            c.disagreement = (0, 0);
            c.late_run = 0;
            c.last_placed = None;
            self.stats.stale_frames += c.held.len() as u64 + c.doubt.is_some() as u64;
            c.held.clear();
            c.doubt = None;
            // Every frame before the gap came from the last generation's pulses.
            c.before_start = c.last_counter;
        }
    }

    /// A frame from before the current start of the pulses: counted, and
    /// its counter kept to anchor the camera across the start gap.
    fn stale(&mut self, ci: usize, f: &Frame) {
        self.stats.stale_frames += 1;
        let c = &mut self.cams[ci];
        c.last_counter = Some(f.frame_counter);
        if c.anchor.is_none() {
            c.before_start = Some(f.frame_counter);
        }
    }

    fn base_floor(&self) -> i64 {
        self.last_session + 1
    }

    /// Adds a frame; completed framesets are appended to `out` in pulse order.
    pub fn push(&mut self, f: Frame, clock: &ClockView, out: &mut Vec<FrameSet>) {
        let ci = f.camera as usize;
        if ci >= self.cams.len() {
            return;
        }
        if clock.generation == 0 {
            self.stale(ci, &f);
            return;
        }
        if clock.generation != self.generation {
            self.new_generation(clock, out);
        }
        self.clock = Some(*clock);
        // With camera timestamps, a frame the host saw late (a scheduling
        // stall) is dated by when it was exposed, not when it arrived.
        let late_us = if f.camera_timestamp_us != 0 {
            self.cams[ci].lateness(f.arrival_us as f64 - f.camera_timestamp_us as f64)
        } else {
            0.0
        };
        let exposure = f.arrival_us as f64 - self.cams[ci].latency_us - late_us;
        let at = clock.pulse_at(exposure);
        let by_clock = (at + 0.25).floor() as i64;
        if exposure < clock.started_us as f64 || by_clock < 1 {
            // Exposed before the first pulse: a trigger from before the start.
            self.stale(ci, &f);
            return;
        }
        if clock
            .stopped_us
            .is_some_and(|t| exposure > t as f64 + clock.period_us / 4.0)
        {
            // Exposed after the pulses stopped: no pulse of this generation.
            self.stale(ci, &f);
            return;
        }
        let cam = &mut self.cams[ci];
        cam.last_counter = Some(f.frame_counter);
        cam.last_arrival_us = f.arrival_us;
        if !cam.live && cam.settling.is_none() {
            // Whatever happened while it was silent (a reboot, a reopen), its
            // counter starts over: it must settle on a new anchor first.
            cam.settling = Some(0);
        }
        if let Some(agree) = cam.settling {
            // Settling: the camera joins framesets again once RESYNC_AFTER
            // frames in a row agree with one anchor, counter and clock alike
            // (its first frames after a reopen may come late, or answer no
            // pulse at all); until then its frames are dropped and counted.
            let agrees = cam
                .anchor
                .is_some_and(|(c0, p0)| p0 + f.frame_counter as i64 - c0 as i64 == by_clock);
            let agree = if agrees { agree + 1 } else { 1 };
            if !agrees {
                cam.anchor = Some((f.frame_counter, by_clock));
            }
            if agree < RESYNC_AFTER {
                cam.settling = Some(agree);
                self.stats.settling_frames += 1;
                return;
            }
            cam.settling = None;
            cam.disagreement = (0, 0);
            if !cam.live {
                cam.live = true;
                self.stats.readded[ci] += 1;
                tracing::info!(
                    camera = ci,
                    "camera delivering again: re-added to framesets"
                );
            }
        }
        if cam.anchor.is_none() && cam.held.is_empty() {
            // Across the start gap the counter is exact: the camera's first
            // frame after its last one from before the gap is pulse 1.
            if let Some(p) = cam
                .before_start
                .take()
                .and_then(|before| across_gap(before, f.frame_counter, at, by_clock))
            {
                tracing::debug!(camera = ci, pulse = p, "anchored across the start gap");
                cam.anchor = Some((f.frame_counter, p));
            }
        }
        if cam.anchor.is_none() {
            // The first frames of a generation are held and placed together.
            if cam.held.len() + 1 < HOLD_FIRST {
                cam.held.push((f, by_clock));
                return;
            }
            let held = std::mem::take(&mut cam.held);
            self.anchor_and_place_held(ci, held, Some((f.frame_counter, by_clock)), clock, out);
        }
        if let (Some(d), Some((c0, p0))) = (&self.cams[ci].doubt, self.cams[ci].anchor) {
            // The frame after a doubtful one settles it: back on the old
            // counter means the host stalled; off by as much as the doubtful
            // frame was means the camera really skipped a trigger.
            let by_old_counter = p0 + f.frame_counter as i64 - c0 as i64;
            // Any other follower (frames bunched up after a long stall) is
            // no proof of a skip: the counter keeps the frame, and a skip
            // that was real shows again on the frames after (the
            // disagreement rule re-anchors then). A frame is never moved
            // onto another pulse on doubtful evidence.
            let skipped = by_clock - by_old_counter == d.by_clock - d.by_counter;
            if !skipped {
                tracing::debug!(
                    camera = ci,
                    pulse = d.by_counter,
                    "a frame exposed late in a host stall kept its counter's pulse"
                );
            }
            self.resolve_doubt(ci, skipped, clock, out);
        }
        let last_sent = self.last_sent;
        let cam = &mut self.cams[ci];
        let pulse = match cam.anchor {
            None => {
                cam.anchor = Some((f.frame_counter, by_clock));
                by_clock
            }
            Some((c0, p0)) => {
                let by_counter = p0 + f.frame_counter as i64 - c0 as i64;
                let off = by_clock - by_counter;
                // The camera's own clock (exposure timestamps) tells how many
                // trigger periods passed since its last frame: when that is not
                // what its counter says, but is what the host clock says, the
                // camera missed (or invented) a trigger: re-anchor now.
                let camera_clock_says_skip = match cam.last_placed {
                    Some((lc, lts, lp)) if f.camera_timestamp_us != 0 && lts != 0 => {
                        let steps =
                            ((f.camera_timestamp_us - lts) as f64 / clock.period_us).round() as i64;
                        steps != f.frame_counter as i64 - lc as i64 && lp + steps == by_clock
                    }
                    _ => false,
                };
                // Frames the counter puts on framesets already sent, frame
                // after frame, while the clock puts them later: the anchor
                // is early (its first frames were placed by a clock not yet
                // fitted). Without this the camera would miss every
                // frameset until it fell silent; the clock need not be
                // trusted for it, only later than the counter.
                cam.late_run = if off > 0 && by_counter <= last_sent {
                    cam.late_run + 1
                } else {
                    0
                };
                let reanchor = if cam.late_run >= RESYNC_AFTER {
                    cam.late_run = 0;
                    Some(
                        "frames late for their framesets while the clock places them later: re-anchored",
                    )
                } else if off == 0 || !clock.trusted() {
                    cam.disagreement = (0, 0);
                    None
                } else if off < 0 {
                    // The host sees frames late, never early: a frame earlier
                    // than the anchor predicts proves the anchor frame was late.
                    Some("frame earlier than its anchor allows: re-anchored")
                } else if camera_clock_says_skip {
                    // Placed once the next frame tells a skip from a stall.
                    cam.doubt = Some(Doubt {
                        frame: f,
                        by_counter,
                        by_clock,
                    });
                    return;
                } else if off >= REANCHOR_AT_ONCE {
                    // No late frame but a counter that started over: settle afresh.
                    self.stats.resyncs += 1;
                    tracing::debug!(
                        camera = ci,
                        by_counter,
                        by_clock,
                        "frame counter far from the clock model: settling on a new anchor"
                    );
                    cam.anchor = Some((f.frame_counter, by_clock));
                    cam.settling = Some(1);
                    self.stats.settling_frames += 1;
                    return;
                } else {
                    // One frame the host saw late (or early) says nothing about the
                    // counter: only a disagreement that holds frame after frame
                    // (a missed trigger) re-anchors the camera.
                    cam.disagreement = if cam.disagreement.0 == off {
                        (off, cam.disagreement.1 + 1)
                    } else {
                        (off, 1)
                    };
                    (cam.disagreement.1 >= RESYNC_AFTER)
                        .then_some("frame counter disagrees with the clock model: re-anchored")
                };
                match reanchor {
                    Some(why) => {
                        self.stats.resyncs += 1;
                        tracing::debug!(camera = ci, by_counter, by_clock, "{why}");
                        cam.anchor = Some((f.frame_counter, by_clock));
                        cam.disagreement = (0, 0);
                        by_clock
                    }
                    None => by_counter,
                }
            }
        };
        if self.place(ci, f, pulse, clock) {
            self.complete_upto(pulse, out);
        }
    }

    /// Places camera `ci`'s doubtful frame: on the clock's pulse when the
    /// camera `skipped` a trigger (re-anchored), else on its counter's.
    fn resolve_doubt(
        &mut self,
        ci: usize,
        skipped: bool,
        clock: &ClockView,
        out: &mut Vec<FrameSet>,
    ) {
        let Some(d) = self.cams[ci].doubt.take() else {
            return;
        };
        let pulse = if !skipped {
            d.by_counter
        } else {
            self.stats.resyncs += 1;
            tracing::debug!(
                camera = ci,
                by_counter = d.by_counter,
                by_clock = d.by_clock,
                "camera skipped a trigger (its timestamps agree with the clock model): re-anchored"
            );
            self.cams[ci].anchor = Some((d.frame.frame_counter, d.by_clock));
            self.cams[ci].disagreement = (0, 0);
            d.by_clock
        };
        if self.place(ci, d.frame, pulse, clock) {
            self.complete_upto(pulse, out);
        }
    }

    /// Puts camera `ci`'s frame into the frameset of `pulse`; false when it
    /// was late or a duplicate (counted).
    fn place(&mut self, ci: usize, f: Frame, pulse: i64, clock: &ClockView) -> bool {
        self.cams[ci].last_placed = Some((f.frame_counter, f.camera_timestamp_us, pulse));
        if pulse <= self.last_sent {
            self.stats.late_frames += 1;
            self.stats.late[ci] += 1;
            if !self.logged_late {
                self.logged_late = true;
                tracing::warn!(
                    camera = ci,
                    pulse,
                    "frame arrived after its frameset was sent: dropped (further late frames are counted)"
                );
            }
            return false;
        }
        let n = self.cams.len();
        let t_us = clock.host_us_of(pulse as f64).max(0.0) as u64;
        let p = self.pending.entry(pulse).or_insert_with(|| Pending {
            t_us,
            frames: (0..n).map(|_| None).collect(),
        });
        if p.frames[ci].is_some() {
            self.stats.duplicate_frames += 1;
            return false;
        }
        p.frames[ci] = Some(f);
        true
    }

    /// Sends the frameset of `pulse` and every older one once every live
    /// camera has delivered to it.
    fn complete_upto(&mut self, pulse: i64, out: &mut Vec<FrameSet>) {
        let Some(p) = self.pending.get(&pulse) else {
            return;
        };
        let done = self
            .cams
            .iter()
            .enumerate()
            .all(|(i, c)| !c.live || p.frames[i].is_some());
        if done {
            let older: Vec<i64> = self.pending.range(..=pulse).map(|(k, _)| *k).collect();
            for k in older {
                self.emit(k, out);
            }
        }
    }

    /// Places held first frames on what they have (more frames never came).
    fn release_held(&mut self, now_us: Option<u64>, out: &mut Vec<FrameSet>) {
        let Some(clock) = self.clock else {
            return;
        };
        for ci in 0..self.cams.len() {
            let overdue = match self.cams[ci].held.first() {
                Some((_, p)) => now_us.is_none_or(|now| {
                    now as f64
                        > clock.host_us_of(*p as f64)
                            + HOLD_FIRST as f64 * clock.period_us
                            + self.s.deadline_us
                }),
                None => false,
            };
            if !overdue {
                continue;
            }
            let held = std::mem::take(&mut self.cams[ci].held);
            self.anchor_and_place_held(ci, held, None, &clock, out);
        }
    }

    /// Anchors camera `ci`'s counter on its held first frames (and `newest`,
    /// the (counter, clock's pulse) of a frame that came with them, placed
    /// by the caller) and places them. A held frame that the anchor puts
    /// before pulse 1 answered a trigger from before the start, however
    /// late it came: it is stale.
    fn anchor_and_place_held(
        &mut self,
        ci: usize,
        held: Vec<(Frame, i64)>,
        newest: Option<(u64, i64)>,
        clock: &ClockView,
        out: &mut Vec<FrameSet>,
    ) {
        let counted = || {
            held.iter()
                .map(|(h, p)| (h.frame_counter, *p))
                .chain(newest)
        };
        let c0 = counted().map(|(c, _)| c).min().unwrap_or(0);
        let p0 = anchor_pulse(c0, counted());
        self.cams[ci].anchor = Some((c0, p0));
        for (h, _) in held {
            let p = p0 + h.frame_counter as i64 - c0 as i64;
            if p < 1 {
                self.stats.stale_frames += 1;
            } else if self.place(ci, h, p, clock) {
                self.complete_upto(p, out);
            }
        }
    }

    /// Sends framesets whose deadline has passed and marks silent cameras.
    pub fn poll(&mut self, now_us: u64, out: &mut Vec<FrameSet>) {
        for (i, c) in self.cams.iter_mut().enumerate() {
            if c.live
                && c.last_arrival_us > 0
                && now_us.saturating_sub(c.last_arrival_us) > self.s.live_timeout_us
            {
                c.live = false;
                tracing::warn!(
                    camera = i,
                    "camera silent: framesets go out without it until it returns"
                );
            }
        }
        self.release_held(Some(now_us), out);
        if let Some(clock) = self.clock {
            // No next frame by the deadline of the pulse after the doubtful
            // one (where the next frame was due): the counter keeps it.
            for ci in 0..self.cams.len() {
                let overdue = self.cams[ci].doubt.as_ref().is_some_and(|d| {
                    let next = d.by_counter.max(d.by_clock) + 1;
                    now_us as f64 > clock.host_us_of(next as f64) + self.s.deadline_us
                });
                if overdue {
                    self.resolve_doubt(ci, false, &clock, out);
                }
            }
        }
        // A held first frame may belong one pulse before the clock's guess,
        // a doubtful one on its counter's pulse: framesets from there on
        // wait for them.
        let hold_from = self
            .cams
            .iter()
            .filter_map(|c| {
                let held = c.held.first().map(|(_, p)| p - 1);
                let doubt = c.doubt.as_ref().map(|d| d.by_counter.min(d.by_clock));
                held.into_iter().chain(doubt).min()
            })
            .min()
            .unwrap_or(i64::MAX);
        let due: Vec<i64> = self
            .pending
            .iter()
            .take_while(|(k, p)| {
                **k < hold_from && now_us as f64 > p.t_us as f64 + self.s.deadline_us
            })
            .map(|(k, _)| *k)
            .collect();
        for k in due {
            self.emit(k, out);
        }
    }

    fn emit(&mut self, k: i64, out: &mut Vec<FrameSet>) {
        let Some(p) = self.pending.remove(&k) else {
            return;
        };
        self.last_sent = self.last_sent.max(k);
        let fs = FrameSet {
            pulse: (self.base + k).max(0) as u64,
            t_us: p.t_us,
            frames: p.frames,
        };
        self.stats.framesets += 1;
        if fs.complete() {
            self.stats.complete += 1;
        } else {
            self.stats.incomplete += 1;
            tracing::debug!(pulse = fs.pulse, missing = ?fs.frames.iter().enumerate().filter(|(_, f)| f.is_none()).map(|(i, _)| i).collect::<Vec<_>>(), "incomplete frameset");
            for (i, f) in fs.frames.iter().enumerate() {
                if f.is_none() {
                    self.stats.missing[i] += 1;
                }
            }
        }
        self.last_session = fs.pulse as i64;
        out.push(fs);
    }

    /// Sends everything pending (at shutdown).
    pub fn flush(&mut self, out: &mut Vec<FrameSet>) {
        self.release_held(None, out);
        if let Some(clock) = self.clock {
            for ci in 0..self.cams.len() {
                self.resolve_doubt(ci, false, &clock, out);
            }
        }
        let keys: Vec<i64> = self.pending.keys().copied().collect();
        for k in keys {
            self.emit(k, out);
        }
    }

    /// Framesets waiting for cameras.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}

/// The pulse of a camera's first frame after the start gap, by its counter
/// `c` against `before`, the counter of its last frame from before the gap:
/// no pulse fires in the gap, so the counter steps once per pulse from the
/// start. `None` when the clock rules that out (`at`: the fractional pulse of
/// the frame's exposure, `by_clock` its pulse by the clock alone): a frame
/// cannot come before its pulse (beyond the clock's ¼-period margin), and
/// one more than [`GAP_MAX_LATE`] pulses late is rather a counter that
/// started over.
fn across_gap(before: u64, c: u64, at: f64, by_clock: i64) -> Option<i64> {
    let p = i64::try_from(c.checked_sub(before)?).ok()?;
    (p >= 1 && p <= by_clock && at - (p as f64) < GAP_MAX_LATE).then_some(p)
}

/// The pulse of counter `c0` from frames (counter, clock pulse): the lowest
/// the frames allow, since lateness only raises a frame's clock pulse.
fn anchor_pulse(c0: u64, frames: impl Iterator<Item = (u64, i64)>) -> i64 {
    frames
        .filter(|(c, _)| *c >= c0)
        .map(|(c, p)| p - (c - c0) as i64)
        .min()
        .unwrap_or(1)
}

/// Groups free-running frames by timestamp.
pub struct FreeRunGrouper<T> {
    queues: Vec<VecDeque<(f64, T)>>,
    /// A frame joins only if it precedes the earliest second frame by this, µs.
    margin_us: f64,
    /// With a camera silent, groups go out once the oldest frame is this old, µs.
    max_wait_us: f64,
}

impl<T> FreeRunGrouper<T> {
    /// `period_us`: the cameras' nominal frame period.
    pub fn new(cameras: usize, period_us: f64) -> Self {
        Self {
            queues: (0..cameras).map(|_| VecDeque::new()).collect(),
            margin_us: period_us / 3.0,
            max_wait_us: 3.0 * period_us,
        }
    }

    pub fn push(&mut self, camera: usize, t_us: f64, item: T) {
        if let Some(q) = self.queues.get_mut(camera) {
            q.push_back((t_us, item));
        }
    }

    /// Pops every group that can be decided at host time `now_us` (use
    /// `f64::INFINITY` to drain). Each group: one optional item per camera.
    pub fn pop(&mut self, now_us: f64, out: &mut Vec<Vec<Option<(f64, T)>>>) {
        loop {
            let oldest = self
                .queues
                .iter()
                .filter_map(|q| q.front().map(|x| x.0))
                .fold(f64::INFINITY, f64::min);
            if !oldest.is_finite() {
                return;
            }
            // Decidable when every camera shows its second frame, or the oldest has waited long enough.
            let all_two = self.queues.iter().all(|q| q.len() >= 2);
            if !all_two && now_us - oldest < self.max_wait_us {
                return;
            }
            let lim = self
                .queues
                .iter()
                .filter_map(|q| q.get(1).map(|x| x.0))
                .fold(f64::INFINITY, f64::min);
            let mut g: Vec<Option<(f64, T)>> = Vec::with_capacity(self.queues.len());
            for q in &mut self.queues {
                let take = q.front().is_some_and(|x| x.0 < lim - self.margin_us);
                g.push(if take { q.pop_front() } else { None });
            }
            if g.iter().all(|x| x.is_none()) {
                // Nothing precedes the limit by the margin: the oldest frame goes alone.
                let i = self
                    .queues
                    .iter()
                    .enumerate()
                    .filter_map(|(i, q)| q.front().map(|x| (i, x.0)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|x| x.0)
                    .expect("oldest exists");
                g[i] = self.queues[i].pop_front();
            }
            out.push(g);
        }
    }
}
