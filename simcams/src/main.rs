//! `simcams`: the simulated capture room's command line.

use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use voxcap_core::config::{RawVolume, Volume};
use voxcap_core::rig::Rig;
use voxcap_core::session::Codec;

#[derive(Parser)]
#[command(
    name = "simcams",
    version,
    about = "A simulated capture room for voxcap"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate a ring rig: cameras evenly on the ceiling edges of a square room.
    Rig {
        #[arg(long)]
        cameras: usize,
        #[arg(long, default_value_t = 648)]
        width: u32,
        #[arg(long, default_value_t = 490)]
        height: u32,
        #[arg(long, default_value_t = 30.0)]
        rate: f64,
        /// Side of the room, mm.
        #[arg(long, default_value_t = 7000.0)]
        room_mm: f64,
        /// Camera height, mm.
        #[arg(long, default_value_t = 2900.0)]
        mount_mm: f64,
        /// Rig name (default: from the output file name).
        #[arg(long)]
        name: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a session: background framesets, then a person performing a motion.
    Render {
        /// A rig file, or `builtin:paper16` / `builtin:lab8`.
        #[arg(long)]
        rig: String,
        /// A humanoid BVH file or `builtin:tpose|arms|walk|jacks`.
        #[arg(long)]
        motion: String,
        /// Person framesets to render (after the background ones).
        #[arg(long)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Empty-room framesets at the start.
        #[arg(long, default_value_t = 10)]
        background_frames: usize,
        /// Also write the true silhouettes.
        #[arg(long)]
        masks: bool,
        /// Cast the body's shadow on the floor.
        #[arg(long)]
        shadow: bool,
        /// Read noise standard deviation, grey levels.
        #[arg(long, default_value_t = 2.0)]
        noise: f32,
        #[arg(long, value_enum, default_value = "png")]
        codec: CodecArg,
        #[arg(long)]
        out: PathBuf,
    },
    /// Report the render rate on one core (paper16 and lab8, a walking person).
    BenchRender {
        /// Seconds to render each rig for.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum CodecArg {
    Raw,
    Png,
}

fn default_volume() -> Volume {
    Volume::validate(&RawVolume::default(), std::path::Path::new("<default>"))
        .expect("default volume is valid")
}

/// A rig by file or built-in name.
pub fn load_rig(spec: &str) -> anyhow::Result<Rig> {
    let v = default_volume();
    match spec {
        "builtin:paper16" => Ok(simcams::rig::RingRig::paper16().build(&v)),
        "builtin:lab8" => Ok(simcams::rig::RingRig::lab8().build(&v)),
        path => Ok(Rig::load(std::path::Path::new(path))?),
    }
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("simcams: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Rig {
            cameras,
            width,
            height,
            rate,
            room_mm,
            mount_mm,
            name,
            out,
        } => {
            anyhow::ensure!((1..=64).contains(&cameras), "--cameras must be 1..=64");
            anyhow::ensure!(
                width >= 16 && height >= 16,
                "--width and --height must be at least 16"
            );
            let v = default_volume();
            let name = name.unwrap_or_else(|| {
                out.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "rig".into())
            });
            let spec = simcams::rig::RingRig {
                cameras,
                width,
                height,
                rate_hz: rate,
                room_mm,
                mount_height_mm: mount_mm,
                name,
                ..simcams::rig::RingRig::paper16()
            };
            let rig = spec.build(&v);
            let text = rig.to_toml(&spec.describe(&v, &rig));
            std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "wrote {} ({} cameras, f = {} px)",
                out.display(),
                rig.cameras.len(),
                rig.cameras[0].intrinsics.fx
            );
            Ok(())
        }
        Cmd::BenchRender { seconds } => {
            let v = default_volume();
            let motion = simcams::motion::builtin::generate("walk", 30.0, 10.0).expect("builtin");
            let (poses, _) = simcams::motion::timeline::person_frames(&motion, &v, 300)
                .map_err(anyhow::Error::msg)?;
            for spec in [
                simcams::rig::RingRig::paper16(),
                simcams::rig::RingRig::lab8(),
            ] {
                let rig = spec.build(&v);
                let mut r = simcams::render::Renderer::new(&rig, Default::default());
                let mut imgs: Vec<Vec<u8>> = rig
                    .cameras
                    .iter()
                    .map(|c| vec![0; (c.width() * c.height()) as usize])
                    .collect();
                let start = std::time::Instant::now();
                let mut n = 0u64;
                while start.elapsed().as_secs_f64() < seconds {
                    r.set_pose(Some(&poses[(n % 300) as usize]));
                    for (i, img) in imgs.iter_mut().enumerate() {
                        r.render(i, n, img, None);
                    }
                    n += 1;
                }
                let rate = n as f64 / start.elapsed().as_secs_f64();
                println!(
                    "{}: {} cameras {}x{}: {:.1} framesets/s on one core ({:.2} ms each)",
                    spec.name,
                    rig.cameras.len(),
                    spec.width,
                    spec.height,
                    rate,
                    1000.0 / rate
                );
            }
            Ok(())
        }
        Cmd::Render {
            rig,
            motion,
            frames,
            seed,
            background_frames,
            masks,
            shadow,
            noise,
            codec,
            out,
        } => {
            anyhow::ensure!(frames > 0, "--frames must be at least 1");
            anyhow::ensure!(
                noise.is_finite() && (0.0..=50.0).contains(&noise),
                "--noise must be 0..=50"
            );
            let rig = load_rig(&rig)?;
            let job = simcams::session::RenderJob {
                motion,
                frames,
                background_frames,
                masks,
                codec: match codec {
                    CodecArg::Raw => Codec::Raw,
                    CodecArg::Png => Codec::Png,
                },
                settings: simcams::render::RenderSettings {
                    seed,
                    noise_sigma: noise,
                    shadow,
                    ..Default::default()
                },
                volume: default_volume(),
            };
            let s = simcams::session::render_session(&rig, &job, &out)?;
            println!(
                "wrote {}: {} framesets ({} background), {:.1} MB, {:.1} s ({:.1} framesets/s); motion rotated {:.0}°, travel x{:.2}",
                out.display(),
                s.framesets,
                background_frames,
                s.bytes as f64 / 1e6,
                s.seconds,
                s.framesets as f64 / s.seconds,
                s.placement.rotation_deg,
                s.placement.travel_scale
            );
            Ok(())
        }
    }
}
