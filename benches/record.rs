//! Recording throughput: the session writer storing the paper's rig, 16
//! cameras at 648×490 (one frameset = 5.08 MB of mono8; 30 fps = 152 MB/s),
//! rendered frames of the simulated room, raw and PNG. Each iteration writes
//! one frameset; the `+fsync` variant also forces it to the disk, the rate a
//! capture room sustains once the page cache is full. The end-to-end figure
//! (fake GigE cameras → barrier → writer thread) is the `write_mb_s` of
//! `voxcap record`'s report, printed by `tests/record.rs` for 16 cameras.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use voxcap_core::config::Config;
use voxcap_core::session::{Codec, FrameRef, Manifest, SessionReader, SessionWriter};

fn frames() -> (Manifest, Vec<Vec<u8>>) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = Config::embedded();
    let job = simcams::session::RenderJob {
        motion: "builtin:walk".into(),
        frames: 40,
        background_frames: 0,
        masks: false,
        codec: Codec::Raw,
        settings: Default::default(),
        volume: cfg.volume,
    };
    let s = dir.path().join("s");
    simcams::session::render_session(&cfg.rig, &job, &s).unwrap();
    let r = SessionReader::open(&s).unwrap();
    let (mut scratch, mut out) = (Vec::new(), Vec::new());
    let mut px = Vec::new();
    for c in 0..cfg.rig.cameras.len() as u16 {
        r.read_frame(35, c, &mut scratch, &mut out).unwrap();
        px.push(out.clone());
    }
    (r.manifest().clone(), px)
}

fn bench(c: &mut Criterion) {
    let (manifest, px) = frames();
    let (w, h) = (648, 490);
    let bytes: usize = px.iter().map(|p| p.len()).sum();
    let mut g = c.benchmark_group("record_paper16");
    g.throughput(Throughput::Bytes(bytes as u64));
    g.sample_size(20);
    for (name, codec, fsync) in [
        ("raw", Codec::Raw, false),
        ("raw+fsync", Codec::Raw, true),
        ("png", Codec::Png, false),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut m = manifest.clone();
        m.codec = codec;
        m.framesets = None;
        let mut writer = SessionWriter::create(&dir.path().join("s"), m).unwrap();
        let mut pulse = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                pulse += 1;
                let refs: Vec<FrameRef> = px
                    .iter()
                    .enumerate()
                    .map(|(i, p)| FrameRef {
                        camera: i as u16,
                        frame_counter: pulse,
                        camera_timestamp_us: pulse as i64 * 33_333,
                        arrival_us: pulse as i64 * 33_333 + 4_000,
                        width: w,
                        height: h,
                        pixels: p,
                    })
                    .collect();
                writer
                    .write_frameset(pulse, pulse as i64 * 33_333, &refs)
                    .unwrap();
                if fsync {
                    writer.sync().unwrap();
                }
            })
        });
        writer.finish().unwrap();
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
