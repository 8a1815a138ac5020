//! Render speed: one frameset (every camera) of the paper16 and lab8 rigs on
//! one core, with the person mid-walk. Target: paper16 at >= 60 framesets/s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use simcams::motion::{builtin, timeline};
use simcams::render::{RenderSettings, Renderer};
use simcams::rig::RingRig;
use voxcap_core::config::{RawVolume, Volume};

fn bench(c: &mut Criterion) {
    let volume = Volume::validate(&RawVolume::default(), std::path::Path::new("-")).unwrap();
    let motion = builtin::generate("walk", 30.0, 4.0).unwrap();
    let (poses, _) = timeline::person_frames(&motion, &volume, 120).unwrap();
    let mut g = c.benchmark_group("render_frameset");
    g.throughput(Throughput::Elements(1));
    for spec in [RingRig::paper16(), RingRig::lab8()] {
        let rig = spec.build(&volume);
        let mut r = Renderer::new(&rig, RenderSettings::default());
        let mut imgs: Vec<Vec<u8>> = rig
            .cameras
            .iter()
            .map(|c| vec![0; (c.width() * c.height()) as usize])
            .collect();
        let mut k = 0u64;
        g.bench_function(spec.name.clone(), |b| {
            b.iter(|| {
                k += 1;
                r.set_pose(Some(&poses[(k % 120) as usize]));
                for (i, img) in imgs.iter_mut().enumerate() {
                    r.render(i, k, img, None);
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
