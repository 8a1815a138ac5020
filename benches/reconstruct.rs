//! Reconstruction speed on the paper16 rig (16 × 648×490) with a walking
//! person: all 16 silhouettes, and the carve at 20, 10, 5 and 2.5 mm over
//! the 2 × 2 × 2.2 m volume — each on one core. Targets (median): silhouettes
//! ≤ 5 ms, carve at 5 mm ≤ 10 ms; cost should grow ~4× per halving.

use criterion::{Criterion, criterion_group, criterion_main};
use simcams::motion::{builtin, timeline};
use simcams::render::{RenderSettings, Renderer};
use voxcap::carve::{CarveRule, Carver, Hull};
use voxcap::silhouette::{BackgroundModel, Segmenter, Silhouette};
use voxcap_core::config::{Config, SilhouetteConfig, Volume};

fn setup() -> (voxcap_core::rig::Rig, BackgroundModel, Vec<Vec<u8>>) {
    let cfg = Config::embedded();
    let rig = cfg.rig.clone();
    let mut r = Renderer::new(&rig, RenderSettings::default());
    let sizes: Vec<(usize, usize)> = rig
        .cameras
        .iter()
        .map(|c| (c.width() as usize, c.height() as usize))
        .collect();
    let mut bg: Vec<Vec<Vec<u8>>> = vec![Vec::new(); rig.cameras.len()];
    r.set_pose(None);
    for f in 0..10 {
        for (c, (w, h)) in sizes.iter().enumerate() {
            let mut img = vec![0; w * h];
            r.render(c, f, &mut img, None);
            bg[c].push(img);
        }
    }
    let refs: Vec<Vec<&[u8]>> = bg
        .iter()
        .map(|v| v.iter().map(|x| x.as_slice()).collect())
        .collect();
    let model = BackgroundModel::learn(&sizes, &refs, &SilhouetteConfig::default()).unwrap();
    let m = builtin::generate("walk", 30.0, 4.0).unwrap();
    let (poses, _) = timeline::person_frames(&m, &cfg.volume, 100).unwrap();
    r.set_pose(Some(&poses[80]));
    let frames = sizes
        .iter()
        .enumerate()
        .map(|(c, (w, h))| {
            let mut img = vec![0; w * h];
            r.render(c, 100, &mut img, None);
            img
        })
        .collect();
    (rig, model, frames)
}

fn bench(c: &mut Criterion) {
    let (rig, model, frames) = setup();
    let cfg = SilhouetteConfig::default();
    let mut seg = Segmenter::new();
    let mut sils: Vec<Silhouette> = model
        .cams
        .iter()
        .map(|b| Silhouette::new(b.width, b.height))
        .collect();
    // Segment once up front, so the carve benches have real silhouettes
    // even when the silhouette bench is filtered out.
    for (i, f) in frames.iter().enumerate() {
        seg.segment(&model.cams[i], f, &cfg, i, &mut sils[i])
            .unwrap();
    }
    c.bench_function("silhouettes_paper16", |b| {
        b.iter(|| {
            for (i, f) in frames.iter().enumerate() {
                seg.segment(&model.cams[i], f, &cfg, i, &mut sils[i])
                    .unwrap();
            }
        })
    });
    // The same without the hysteresis (`silhouette.hysteresis = 0`).
    let hyst = SilhouetteConfig {
        hysteresis: 0.0,
        ..SilhouetteConfig::default()
    };
    let mut hyst_sils = sils.clone();
    c.bench_function("silhouettes_paper16_no_hysteresis", |b| {
        b.iter(|| {
            for (i, f) in frames.iter().enumerate() {
                seg.segment(&model.cams[i], f, &hyst, i, &mut hyst_sils[i])
                    .unwrap();
            }
        })
    });
    let refs: Vec<Option<&Silhouette>> = sils.iter().map(Some).collect();
    let base = Config::embedded().volume;
    let mut g = c.benchmark_group("carve_paper16");
    g.sample_size(30);
    for voxel in [20.0, 10.0, 5.0, 2.5] {
        let volume = Volume {
            voxel_mm: voxel,
            ..base
        };
        let mut carver = Carver::with_rule(
            &rig.cameras,
            &volume,
            32,
            0,
            CarveRule::Footprint { margin_px: 0.5 },
        )
        .unwrap();
        let mut hull = Hull::default();
        carver.carve_serial(&refs, &mut hull).unwrap();
        eprintln!(
            "carve at {voxel} mm: {} occupied, {} surface voxels; {:?}",
            hull.occupied,
            hull.surface_count(),
            hull.stats
        );
        g.bench_function(format!("{voxel}mm"), |b| {
            b.iter(|| carver.carve_serial(&refs, &mut hull).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
