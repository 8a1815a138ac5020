//! Tracking speed on the paper16 rig at 5 mm, one core: a walking person's
//! hulls (carved once, before timing). The tracker starts from the measured
//! T-pose and is warmed up on the walk's first 30 framesets; each iteration
//! then tracks the next 30 from where the warm-up ended (one continuous walk,
//! no jump back in time). Target (median): ≤ 10 ms per frameset.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use voxcap::carve::Hull;
use voxcap::reconstruct::{Reconstructor, background_from_session};
use voxcap::replay::track_params;
use voxcap::track::Tracker;
use voxcap::track::init::{fit_tpose, initial_state};
use voxcap_core::config::Config;
use voxcap_core::session::{Codec, SessionReader};

const FRAMES: usize = 30;
/// Timed passes over the same framesets for the median.
const PASSES: usize = 7;

fn hulls() -> (Vec<Hull>, voxcap::track::init::TPoseFit) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::embedded();
    let job = simcams::session::RenderJob {
        motion: "builtin:walk".into(),
        frames: 60 + 2 * FRAMES,
        background_frames: 10,
        masks: false,
        codec: Codec::Raw,
        settings: Default::default(),
        volume: cfg.volume,
    };
    let s = dir.path().join("s");
    simcams::session::render_session(&cfg.rig, &job, &s).unwrap();
    let r = SessionReader::open(&s).unwrap();
    let bg = background_from_session(&r, &cfg.raw.silhouette).unwrap();
    let mut rec = Reconstructor::new(
        &cfg.rig,
        &cfg.volume,
        &cfg.raw.silhouette,
        &cfg.raw.carve,
        bg,
    )
    .unwrap();
    let n = cfg.rig.cameras.len();
    let (mut scratch, mut bufs) = (Vec::new(), vec![Vec::new(); n]);
    let mut carve = |i: usize| -> Hull {
        for (c, b) in bufs.iter_mut().enumerate() {
            r.read_frame(i, c as u16, &mut scratch, b).unwrap();
        }
        let f: Vec<Option<&[u8]>> = bufs.iter().map(|b| Some(b.as_slice())).collect();
        rec.process(&f).unwrap().clone()
    };
    let fit = fit_tpose(&carve(10), cfg.volume.voxel_mm).unwrap();
    // The walk proper starts after the T-pose hold and blend (1.5 s).
    let hulls = (0..2 * FRAMES).map(|k| carve(10 + 45 + k)).collect();
    (hulls, fit)
}

/// The CPU's model name, family and model (Linux's `/proc/cpuinfo`), for
/// the printed figure: the same code reads 7 ms a frameset on one AMD EPYC
/// and 32 ms on another (family 23 model 1, the first Zen, at 2.0 GHz).
fn cpu_name() -> String {
    let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") else {
        return "CPU unknown".into();
    };
    let field = |key: &str| {
        info.lines()
            .filter_map(|l| l.split_once(':'))
            .find(|(k, _)| k.trim() == key)
            .map(|(_, v)| v.trim().to_string())
    };
    format!(
        "{}, family {} model {}",
        field("model name").unwrap_or_else(|| "CPU unknown".into()),
        field("cpu family").unwrap_or_else(|| "?".into()),
        field("model").unwrap_or_else(|| "?".into()),
    )
}

fn bench(c: &mut Criterion) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .ok();
    let cfg = Config::embedded();
    let (hulls, fit) = hulls();
    let params = track_params(&cfg, cfg.volume.voxel_mm);
    // Warm the tracker up on the walk, then time the 30 framesets after.
    let (warm_up, timed) = hulls.split_at(FRAMES);
    let mut warm = Tracker::new(fit.profile.clone(), initial_state(&fit), params.clone());
    for h in warm_up {
        warm.track(h);
    }
    let start = *warm.state();
    // The figure is the median per frameset: time each one (the
    // criterion figure below is their mean). On a shared machine one pass
    // varies by a third from run to run, so the 30 framesets are tracked in
    // `PASSES` passes, each from the same start, and the median is over all
    // of them (each pass's median is printed too).
    let mut all = Vec::new();
    let mut pass_medians = Vec::new();
    for _ in 0..PASSES {
        let mut t = Tracker::new(fit.profile.clone(), start, params.clone());
        let mut ms: Vec<f64> = timed
            .iter()
            .map(|h| {
                let t0 = std::time::Instant::now();
                t.track(h);
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        pass_medians.push(format!("{:.1}", ms[ms.len() / 2]));
        all.extend(ms);
    }
    all.sort_by(f64::total_cmp);
    eprintln!(
        "track per frameset over {PASSES} passes of {} framesets: median {:.1} ms, p90 {:.1} ms, \
         max {:.1} ms; each pass's median {} ({} kernels, {})",
        timed.len(),
        all[all.len() / 2],
        all[all.len() * 9 / 10],
        all[all.len() - 1],
        pass_medians.join(", "),
        voxcap::track::fitness::kernel_build(),
        cpu_name(),
    );
    let mut g = c.benchmark_group("track_paper16_5mm");
    g.throughput(Throughput::Elements(FRAMES as u64));
    g.sample_size(10);
    g.bench_function("walk", |b| {
        b.iter(|| {
            let mut t = Tracker::new(fit.profile.clone(), start, params.clone());
            for h in timed {
                t.track(h);
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
