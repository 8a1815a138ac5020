//! The frame-sync barrier: triggered framesets from jittered, lossy,
//! reordered camera streams, and free-running grouping checked against the
//! real 4-webcam timestamps of Caliscope's test session.

use proptest::prelude::*;
use std::sync::Arc;
use voxcap::acquire::{Frame, FramePool};
use voxcap::sync::{BarrierSettings, ClockView, FrameSet, FreeRunGrouper, PulseBarrier};
use voxcap::trigger::clock::ClockFit;

const PERIOD: f64 = 1e6 / 30.0;

fn frame(pool: &Arc<FramePool>, camera: u16, counter: u64, arrival_us: u64) -> Frame {
    frame_ts(pool, camera, counter, arrival_us, 0)
}

/// A frame with the camera's exposure timestamp (its own clock, µs).
fn frame_ts(
    pool: &Arc<FramePool>,
    camera: u16,
    counter: u64,
    arrival_us: u64,
    camera_timestamp_us: i64,
) -> Frame {
    // Tests hold few frames at once; a larger pool would only hide leaks.
    let pixels = pool.take().expect("pool big enough for the test");
    Frame {
        camera,
        frame_counter: counter,
        camera_timestamp_us,
        arrival_us,
        width: 1,
        height: 1,
        pixels,
    }
}

fn clock(generation: u64, started_us: u64) -> ClockView {
    let fit = ClockFit {
        gain_us: PERIOD,
        offset_us: started_us as f64,
        residual_rms_us: 300.0,
        residual_max_us: 900.0,
        samples: 50,
    };
    ClockView {
        generation,
        started_us,
        stopped_us: None,
        period_us: PERIOD,
        fit: Some(fit),
    }
}

/// One camera event: (camera, counter, arrival µs, true pulse).
type Event = (u16, u64, u64, u64);

fn run(events: &[Event], cams: usize, clk: ClockView) -> (Vec<FrameSet>, PulseBarrier) {
    let pool = FramePool::new(events.len() + 1, 1);
    let settings = BarrierSettings {
        deadline_us: 25_000.0,
        live_timeout_us: 500_000,
        latency_us: vec![0.0; cams],
    };
    let mut b = PulseBarrier::new(cams, settings);
    let mut out = Vec::new();
    let mut now = 0;
    for &(c, counter, t, p) in events {
        now = now.max(t);
        b.poll(now, &mut out);
        // Each camera's clock has its own origin; it stamps the exposure, at the pulse.
        let ts = 77_000_000 * (c as i64 + 1) + (p as f64 * PERIOD) as i64;
        b.push(frame_ts(&pool, c, counter, t, ts), &clk, &mut out);
    }
    b.poll(now + 1_000_000, &mut out);
    b.flush(&mut out);
    (out, b)
}

/// Framesets of pulses 1..=n, each complete, each frame on its own pulse
/// (camera `c`'s frame of pulse `p` has counter `counter_base * c + p`).
fn assert_complete_on_own_pulses(out: &[FrameSet], n: usize, counter_base: u64) {
    assert_eq!(out.len(), n);
    for (i, fs) in out.iter().enumerate() {
        assert_eq!(fs.pulse, i as u64 + 1);
        assert!(fs.complete(), "pulse {} incomplete", fs.pulse);
        for f in fs.frames.iter().flatten() {
            assert_eq!(f.frame_counter - counter_base * f.camera as u64, fs.pulse);
        }
    }
}

#[test]
fn every_frame_lands_on_its_pulse() {
    // 4 cameras, 60 pulses, arrival 2–9 ms after the pulse, counters from
    // arbitrary bases; camera 2 misses pulse 20's trigger; camera 3 is
    // delivered out of order with camera 0.
    let start = 10_000_000u64;
    let mut ev: Vec<Event> = Vec::new();
    for p in 1..=60u64 {
        for c in 0..4u16 {
            if c == 2 && p == 20 {
                continue;
            }
            let skipped = if c == 2 && p > 20 { 1 } else { 0 };
            let counter = 500 * c as u64 + p - skipped;
            let t =
                start + (p as f64 * PERIOD) as u64 + 2_000 + 1_700 * c as u64 + (p * 37 % 11) * 100;
            ev.push((c, counter, t, p));
        }
    }
    ev.sort_by_key(|e| e.2);
    let (out, b) = run(&ev, 4, clock(1, start));
    assert_eq!(out.len(), 60);
    for (i, fs) in out.iter().enumerate() {
        assert_eq!(fs.pulse, i as u64 + 1, "consecutive pulses from 1");
        for f in fs.frames.iter().flatten() {
            let truth = ev
                .iter()
                .find(|e| e.0 == f.camera && e.1 == f.frame_counter)
                .unwrap()
                .3;
            assert_eq!(
                truth, fs.pulse,
                "camera {} frame {} on the wrong pulse",
                f.camera, f.frame_counter
            );
        }
    }
    assert!(!out[19].complete() && out[19].frames[2].is_none());
    assert_eq!(b.stats.incomplete, 1);
    assert_eq!(b.stats.missing[2], 1);
    assert_eq!(
        b.stats.resyncs, 1,
        "camera 2's counter re-anchored after the skipped trigger"
    );
}

#[test]
fn frames_of_the_last_pulses_before_a_stop_still_land() {
    // 4 cameras, 30 pulses, then `S0` 1 ms after pulse 30 fired: frames of
    // pulses 29 and 30 arrive after the stop (2–9 ms after their pulse) and
    // still belong to the generation. A frame exposed 2 periods after the
    // stop answers no pulse of it: stale, not placed on pulse 32.
    let start = 10_000_000u64;
    let stop = start + (30.0 * PERIOD) as u64 + 1_000;
    let mut ev: Vec<Event> = Vec::new();
    for p in 1..=30u64 {
        for c in 0..4u16 {
            let t = start + (p as f64 * PERIOD) as u64 + 2_000 + 1_700 * c as u64;
            ev.push((c, 300 * c as u64 + p, t, p));
        }
    }
    ev.push((0, 32, start + (32.0 * PERIOD) as u64 + 2_000, 32));
    ev.sort_by_key(|e| e.2);
    let after_stop = ev.iter().filter(|e| e.2 > stop).count();
    assert!(after_stop >= 4, "{after_stop} frames arrive after the stop");
    let clk = ClockView {
        stopped_us: Some(stop),
        ..clock(1, start)
    };
    let (out, b) = run(&ev, 4, clk);
    assert_eq!(out.len(), 30, "pulses 1..=30 and none after");
    assert!(out.iter().all(|fs| fs.complete()), "{:?}", b.stats);
    assert_eq!(out.last().unwrap().pulse, 30);
    assert_eq!(b.stats.stale_frames, 1, "the frame from after the stop");
    assert_eq!(b.stats.late_frames, 0);
}

/// 16 cameras that stamp frames with host time (like Aravis's fake camera,
/// or USB cameras), pulses 1..=`pulses`: camera `c`'s frame `p` (counter
/// `100 c + p`) is exposed at `exposed(p, c)` host µs and arrives 4 ms later.
/// Deadline 120 ms, as in the 16-camera recording test.
fn host_stamped_16(
    start: u64,
    pulses: u64,
    exposed: impl Fn(u64, u16) -> f64,
) -> (Vec<FrameSet>, PulseBarrier) {
    let pool = FramePool::new(16 * (pulses as usize + 2), 1);
    let mut b = PulseBarrier::new(
        16,
        BarrierSettings {
            deadline_us: 120_000.0,
            live_timeout_us: 500_000,
            latency_us: vec![0.0; 16],
        },
    );
    let clk = clock(1, start);
    let mut out = Vec::new();
    for p in 1..=pulses {
        for c in 0..16u16 {
            let t = exposed(p, c);
            let arrival = (t + 4_000.0) as u64;
            b.poll(arrival, &mut out);
            let f = frame_ts(&pool, c, 100 * c as u64 + p, arrival, t as i64);
            b.push(f, &clk, &mut out);
        }
    }
    b.poll(start + (pulses + 1) * PERIOD as u64 + 200_000, &mut out);
    b.flush(&mut out);
    (out, b)
}

#[test]
fn a_host_stall_that_delays_every_exposure_is_no_skipped_trigger() {
    // A 0.8-period host stall delays pulse 40's exposure on every camera at
    // once, timestamps included, so the clock and the camera timestamps both
    // say pulse 41. The next frames come on time and on their counters:
    // nobody skipped a trigger.
    let start = 10_000_000u64;
    let (out, b) = host_stamped_16(start, 60, |p, c| {
        let stall = if p == 40 { 0.8 * PERIOD } else { 0.0 };
        start as f64 + p as f64 * PERIOD + stall + 40.0 * c as f64
    });
    assert_complete_on_own_pulses(&out, 60, 100);
    assert_eq!(
        (
            b.stats.resyncs,
            b.stats.late_frames,
            b.stats.duplicate_frames
        ),
        (0, 0, 0)
    );
}

#[test]
fn frames_bunched_up_after_a_long_stall_are_never_misplaced() {
    // As CI saw it: a stall of about three periods holds back pulses
    // 129–131 on all 16 cameras, which then arrive bunched 2 ms apart. The
    // clock puts them all on pulse 132; their counters are right. Every
    // frame lands on its own pulse or is counted late, never on another
    // pulse, and nothing is re-anchored.
    let start = 10_000_000u64;
    let (out, b) = host_stamped_16(start, 200, |p, c| {
        let at = if (129..=131).contains(&p) {
            132.0 * PERIOD + 2_000.0 * (p - 129) as f64
        } else {
            p as f64 * PERIOD
        };
        start as f64 + at + 40.0 * c as f64
    });
    let mut placed = 0u64;
    for fs in &out {
        for f in fs.frames.iter().flatten() {
            assert_eq!(
                f.frame_counter - 100 * f.camera as u64,
                fs.pulse,
                "camera {} frame on the wrong pulse",
                f.camera
            );
            placed += 1;
        }
    }
    assert_eq!(
        placed + b.stats.late_frames + b.stats.duplicate_frames,
        16 * 200
    );
    assert_eq!(b.stats.resyncs, 0);
    assert!(
        out.iter()
            .filter(|fs| fs.pulse > 140)
            .all(|fs| fs.complete())
    );
}

#[test]
fn a_late_first_frame_lands_on_its_own_pulse() {
    // Camera 1's first frame after the start arrives 0.85 periods late: the
    // clock alone would put it on pulse 2. It is held until its second frame,
    // whose counter says it came one pulse before.
    let start = 10_000_000u64;
    let mut ev: Vec<Event> = Vec::new();
    for p in 1..=30u64 {
        for c in 0..4u16 {
            let late = if c == 1 && p == 1 {
                0.85 * PERIOD
            } else {
                3_000.0
            };
            let t = start + (p as f64 * PERIOD + late) as u64 + 300 * c as u64;
            ev.push((c, 1000 * c as u64 + p, t, p));
        }
    }
    ev.sort_by_key(|e| e.2);
    let (out, b) = run(&ev, 4, clock(1, start));
    assert_complete_on_own_pulses(&out, 30, 1000);
    assert_eq!(
        (
            b.stats.duplicate_frames,
            b.stats.late_frames,
            b.stats.incomplete
        ),
        (0, 0, 0)
    );
}

/// Cameras `0..cams` on time for pulses `1..=pulses`: each frame 3 ms
/// (plus 0.3 ms a camera) after its pulse, counters from `1000 · camera`.
fn on_time(start: u64, pulses: u64, cams: u16) -> impl Iterator<Item = Event> {
    (1..=pulses).flat_map(move |p| {
        (0..cams).map(move |c| {
            let t = start + (p as f64 * PERIOD) as u64 + 3_000 + 300 * c as u64;
            (c, 1000 * c as u64 + p, t, p)
        })
    })
}

#[test]
fn a_frame_exposed_before_the_start_that_arrives_late_is_stale_not_pulse_1() {
    // Camera 3 sent no frame before the start gap (it opened just before
    // `S1`), and its first frame answers a trigger from before the start (a
    // fake GigE camera's priming frame) but arrives 0.8 periods after it, where
    // the clock alone says pulse 1. Its counter says it came one trigger
    // before the frame of pulse 1: it is stale. (Seen on a loaded host with 16
    // fake cameras: the frame was put on pulse 1 and the camera's next four
    // frames one pulse early each.)
    let start = 10_000_000u64;
    let mut ev: Vec<Event> = vec![(3, 3000, start + (0.8 * PERIOD) as u64, 0)];
    ev.extend(on_time(start, 30, 4));
    ev.sort_by_key(|e| e.2);
    let (out, b) = run(&ev, 4, clock(1, start));
    assert_complete_on_own_pulses(&out, 30, 1000);
    assert_eq!(
        (b.stats.stale_frames, b.stats.late_frames, b.stats.resyncs),
        (1, 0, 0)
    );
}

#[test]
fn a_stale_first_frame_of_a_camera_that_goes_silent_is_stale_too() {
    // As above, but camera 3 sends only its frame from before the start and
    // its frame of pulse 1, then nothing: too few to hold, they are placed
    // when overdue, on the anchor they give. The first is stale there too,
    // not a late frame of pulse 0.
    let start = 10_000_000u64;
    let mut ev: Vec<Event> = vec![
        (3, 3000, start + (0.8 * PERIOD) as u64, 0),
        (3, 3001, start + PERIOD as u64 + 3_900, 1),
    ];
    ev.extend(on_time(start, 30, 3));
    ev.sort_by_key(|e| e.2);
    let (out, b) = run(&ev, 4, clock(1, start));
    assert_eq!(out.len(), 30);
    assert_eq!(
        (b.stats.stale_frames, b.stats.late_frames, b.stats.complete),
        (1, 0, 1),
        "{:?}",
        b.stats
    );
    // Pulse 1 is whole, with camera 3's frame of pulse 1; the rest lack it.
    assert!(out[0].complete());
    assert_eq!(
        out[0].frames[3].as_ref().map(|f| f.frame_counter),
        Some(3001)
    );
    assert_eq!(b.stats.missing, vec![0, 0, 0, 29]);
}

/// Lateness (in periods) of camera `c`'s frame of pulse `p` after a start:
/// as the 16 fake GigE cameras at 648×490 were seen on a loaded 2-core
/// machine, where the first frames came 0.4–1.8 periods after their pulse
/// and the later ones 0.2–0.75.
fn start_lateness(p: u64, c: u16) -> f64 {
    let spread = (c as u64 * 7 + p * 3) % 10;
    match p {
        1 => 0.8 + 0.1 * spread as f64,
        2 | 3 => 0.78 + 0.01 * spread as f64,
        _ => 0.2 + 0.05 * spread as f64,
    }
}

#[test]
fn first_frames_a_period_late_are_anchored_across_the_start_gap() {
    // 16 cameras each delivered one frame before the start (a priming
    // trigger, or the triggerbox's own pulses before `S0`), then nothing in
    // the start gap. After `S1` the first three frames of every camera came
    // later than ¾ of a period, so the clock alone puts each of them one
    // pulse late; the counters across the gap put them right. Camera 5's
    // frame of pulse 1 was lost (its counter still stepped). Then the
    // triggerbox restarts, and the cameras' counters run on.
    let pool = FramePool::new(16 * 80, 1);
    let mut b = PulseBarrier::new(
        16,
        BarrierSettings {
            deadline_us: 120_000.0,
            // The restart comes back before the cameras count as silent.
            live_timeout_us: 1_000_000,
            latency_us: vec![0.0; 16],
        },
    );
    let mut out = Vec::new();
    let before = ClockView::default();
    let s1 = 10_000_000u64;
    // Pulses 1..=30 end 1.03 s after S1; the restart's gap is half a second.
    let s2 = s1 + 1_500_000;
    // (camera, counter, arrival, generation start, pulse of that generation).
    let mut ev: Vec<(u16, u64, u64, u64, u64)> = Vec::new();
    for c in 0..16u16 {
        let counter0 = 65_000 + 900 * c as u64;
        for (gen_start, pulses, counter_at_start) in [(s1, 30, counter0), (s2, 20, counter0 + 30)] {
            for p in 1..=pulses {
                if c == 5 && p == 1 && gen_start == s1 {
                    continue;
                }
                let t = gen_start as f64 + (p as f64 + start_lateness(p, c)) * PERIOD;
                ev.push((c, counter_at_start + p, t as u64, gen_start, p));
            }
        }
    }
    ev.sort_by_key(|e| e.2);
    for c in 0..16u16 {
        // The frame before the gap.
        let f = frame(&pool, c, 65_000 + 900 * c as u64, s1 - 400_000);
        b.push(f, &before, &mut out);
    }
    assert!(out.is_empty());
    for &(c, counter, t, gen_start, _) in &ev {
        b.poll(t, &mut out);
        let generation = if gen_start == s1 { 1 } else { 2 };
        b.push(
            frame(&pool, c, counter, t),
            &rough_clock(generation, gen_start),
            &mut out,
        );
    }
    b.poll(s2 + 2_000_000, &mut out);
    b.flush(&mut out);
    // Generation 2 starts 1.5 s (45 periods) after generation 1.
    let session = |gen_start: u64, p: u64| if gen_start == s1 { p } else { 45 + p };
    assert_eq!(out.len(), 50);
    for fs in &out {
        let missing: Vec<usize> = (0..16).filter(|&i| fs.frames[i].is_none()).collect();
        let want: Vec<usize> = if fs.pulse == 1 { vec![5] } else { vec![] };
        assert_eq!(missing, want, "pulse {}", fs.pulse);
        for f in fs.frames.iter().flatten() {
            let e = ev
                .iter()
                .find(|e| e.0 == f.camera && e.1 == f.frame_counter)
                .unwrap();
            assert_eq!(
                session(e.3, e.4),
                fs.pulse,
                "camera {} frame {} on the wrong pulse",
                f.camera,
                f.frame_counter
            );
        }
    }
    assert_eq!(
        (
            b.stats.late_frames,
            b.stats.duplicate_frames,
            b.stats.resyncs,
            b.stats.stale_frames
        ),
        (0, 0, 0, 16)
    );
}

/// The clock model before it has samples: the start, then the nominal period.
fn rough_clock(generation: u64, started_us: u64) -> ClockView {
    ClockView {
        generation,
        started_us,
        stopped_us: None,
        period_us: PERIOD,
        fit: None,
    }
}

#[test]
fn restarts_keep_session_pulses_increasing() {
    let pool = FramePool::new(64, 1);
    let settings = BarrierSettings {
        deadline_us: 25_000.0,
        live_timeout_us: 500_000,
        latency_us: vec![0.0; 2],
    };
    let mut b = PulseBarrier::new(2, settings);
    let mut out = Vec::new();
    let s1 = 1_000_000u64;
    for p in 1..=10u64 {
        for c in 0..2 {
            b.push(
                frame(&pool, c, p, s1 + (p as f64 * PERIOD) as u64 + 3000),
                &clock(1, s1),
                &mut out,
            );
        }
    }
    drop(out.drain(..));
    // The triggerbox restarted 2 s later: its counter begins at 1 again.
    let s2 = s1 + 2_000_000;
    for p in 1..=5u64 {
        for c in 0..2 {
            b.push(
                frame(&pool, c, 100 + p, s2 + (p as f64 * PERIOD) as u64 + 3000),
                &clock(2, s2),
                &mut out,
            );
        }
    }
    let pulses: Vec<u64> = out.iter().map(|f| f.pulse).collect();
    assert_eq!(pulses.len(), 5);
    assert!(
        pulses[0] > 10,
        "after the first generation's pulses: {pulses:?}"
    );
    assert_eq!(pulses[0], 60 + 1, "2 s at 30 Hz later");
    assert!(pulses.windows(2).all(|w| w[1] == w[0] + 1));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Arbitrary drops, jitter and late deliveries: no frame is in two
    /// framesets, none on a wrong pulse, pulses strictly increase, and every
    /// frame is either in a frameset or counted as dropped.
    #[test]
    fn no_frame_twice_and_none_misplaced(
        drops in proptest::collection::vec(any::<bool>(), 3 * 40),
        jitter in proptest::collection::vec(0u64..20_000, 3 * 40),
        late in proptest::collection::vec(0u64..100_000, 3 * 40),
        late_mask in proptest::collection::vec(proptest::bool::weighted(0.05), 3 * 40),
    ) {
        let start = 5_000_000u64;
        let mut ev: Vec<Event> = Vec::new();
        for p in 1..=40u64 {
            for c in 0..3u16 {
                let i = (p as usize - 1) * 3 + c as usize;
                if drops[i] && p % 3 == 0 { continue; }
                let extra = if late_mask[i] { late[i] } else { 0 };
                let t = start + (p as f64 * PERIOD) as u64 + 1000 + jitter[i] + extra;
                ev.push((c, 10_000 * c as u64 + p, t, p));
            }
        }
        ev.sort_by_key(|e| e.2);
        let (out, b) = run(&ev, 3, clock(1, start));
        let mut seen = std::collections::HashSet::new();
        let mut last = 0;
        let mut placed = 0u64;
        for fs in &out {
            prop_assert!(fs.pulse > last);
            last = fs.pulse;
            for f in fs.frames.iter().flatten() {
                prop_assert!(seen.insert((f.camera, f.frame_counter)), "frame twice");
                let truth = ev.iter().find(|e| e.0 == f.camera && e.1 == f.frame_counter).unwrap().3;
                // Late frames may be re-anchored; frames within ¾ period of their pulse are exact.
                let e = ev.iter().find(|e| e.0 == f.camera && e.1 == f.frame_counter).unwrap();
                if e.2 < start + (truth as f64 * PERIOD) as u64 + 24_000 {
                    prop_assert_eq!(truth, fs.pulse);
                }
                placed += 1;
            }
        }
        prop_assert_eq!(placed + b.stats.late_frames + b.stats.duplicate_frames, ev.len() as u64);
    }
}

#[test]
fn free_run_grouping_matches_caliscope_sync_index() {
    let csv = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/timestamps/caliscope_4webcam_timestamps.csv"
    ))
    .unwrap();
    let mut rows: Vec<(u64, usize, f64)> = Vec::new();
    for (i, line) in csv.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 3, "line {}", i + 1);
        rows.push((
            f[0].parse().unwrap(),
            f[1].parse().unwrap(),
            f[2].parse::<f64>().unwrap() * 1e6,
        ));
    }
    // Arrival order: by time, as a live grouper would see them.
    let mut order = rows.clone();
    order.sort_by(|a, b| a.2.total_cmp(&b.2));
    let mut g = FreeRunGrouper::new(4, PERIOD);
    let mut groups = Vec::new();
    for (sync, cam, t) in &order {
        g.push(*cam, *t, *sync);
        g.pop(*t, &mut groups);
    }
    g.pop(f64::INFINITY, &mut groups);
    let n_sync = rows
        .iter()
        .map(|r| r.0)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert_eq!(groups.len(), n_sync, "one group per sync_index");
    let mut mixed = 0;
    let mut members = 0;
    for grp in &groups {
        let ids: std::collections::BTreeSet<u64> = grp.iter().flatten().map(|x| x.1).collect();
        members += grp.iter().flatten().count();
        if ids.len() != 1 {
            mixed += 1;
        }
    }
    assert_eq!(members, rows.len(), "every frame grouped once");
    assert_eq!(mixed, 0, "groups that mix sync indices");
}

#[test]
fn a_camera_anchored_early_by_an_unfitted_clock_is_re_anchored_by_its_late_frames() {
    // Two cameras, the clock not yet fitted (no residuals: its disagreement
    // with a counter is not trusted). Camera 1 missed three triggers among
    // its first held frames, so the lowest pulse they allow anchors it
    // three pulses early: every later frame its counter places lands on a
    // frameset already sent. Three such frames in a row re-anchor it on
    // the clock, and it delivers to every frameset after that.
    let start = 10_000_000u64;
    let mut ev: Vec<Event> = Vec::new();
    for p in 1..=40u64 {
        ev.push((0, 1_000 + p, start + (p as f64 * PERIOD) as u64 + 3_000, p));
        // Camera 1: pulses 2, 6, 7, 8, ... with counters 10, 11, 12, 13, ...
        if p == 2 || p >= 6 {
            let counter = if p == 2 { 10 } else { 11 + (p - 6) };
            ev.push((1, counter, start + (p as f64 * PERIOD) as u64 + 5_000, p));
        }
    }
    ev.sort_by_key(|e| e.2);
    let (out, b) = run(&ev, 2, rough_clock(1, start));
    assert_eq!(out.len(), 40);
    // Its held frames went three pulses early (dropped or misplaced), and
    // so did its frames until the third late one re-anchored it.
    let from = 12;
    for fs in &out[from..] {
        let f = fs.frames[1]
            .as_ref()
            .expect("camera 1 delivers after the re-anchor");
        let truth = ev
            .iter()
            .find(|e| e.0 == 1 && e.1 == f.frame_counter)
            .unwrap()
            .3;
        assert_eq!(
            truth, fs.pulse,
            "camera 1 frame {} on the wrong pulse",
            f.frame_counter
        );
    }
    // Missing: the four pulses it never saw (1, 3, 4, 5) and two more while
    // it was anchored early.
    assert_eq!(b.stats.missing[1], 6, "{:?}", b.stats);
    assert_eq!(b.stats.resyncs, 1, "{:?}", b.stats);
}
