//! `voxcap`: a thin command line over the library.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use voxcap_core::config::Config;

#[derive(Parser)]
#[command(
    name = "voxcap",
    version,
    about = "Real-time markerless multi-camera motion capture"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the daemon: cameras → sync → silhouettes → carving → tracking →
    /// viewer, streams and pose files. With no --config: the embedded
    /// simulated capture room.
    Run {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Serve HTTP (viewer, /ws, /metrics, /health) here instead of the config's `http.listen`.
        #[arg(long)]
        http: Option<std::net::SocketAddr>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Validate a config file, or read every byte of a session.
    Check {
        /// The config to validate (default: the embedded one).
        #[arg(long)]
        config: Option<PathBuf>,
        /// A session directory to verify instead.
        session: Option<PathBuf>,
    },
    /// Show what a session holds.
    Info {
        session: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Run a recorded session through the whole pipeline.
    Replay {
        session: PathBuf,
        /// Pipeline settings (default: the embedded config; the rig is the session's).
        #[arg(long)]
        config: Option<PathBuf>,
        /// As fast as possible instead of in real time.
        #[arg(long)]
        fast: bool,
        /// Write every pose as a JSON line.
        #[arg(long)]
        poses: Option<PathBuf>,
        /// Write the report (timings, accuracy, prediction errors) as JSON.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Seconds after the first person frameset (the T-pose) that are not scored.
        #[arg(long, default_value_t = 1.5)]
        skip_s: f64,
        /// Save the body profile measured from the T-pose (load it later with
        /// `[track] profile = FILE`).
        #[arg(long)]
        save_profile: Option<PathBuf>,
        /// Serve the viewer and the WebSocket pose stream (`/ws`) on this
        /// address (default: the config's `http.listen`), and send the
        /// config's OSC/VMC outputs.
        #[arg(long, num_args = 0..=1, default_missing_value = "config")]
        serve: Option<String>,
        /// With --serve: start only when this many WebSocket clients are connected.
        #[arg(long, default_value_t = 0, requires = "serve")]
        wait_clients: usize,
        /// With --serve: keep serving the last pose this many seconds after the end.
        #[arg(long, default_value_t = 0.0, requires = "serve")]
        linger_s: f64,
    },
    /// Record a session from the cameras a config names.
    Record {
        #[arg(long)]
        config: PathBuf,
        /// The session directory to create.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long, conflicts_with = "framesets")]
        seconds: Option<f64>,
        /// Stop after this many framesets.
        #[arg(long)]
        framesets: Option<u64>,
    },
    /// Carve one frameset of a session into a PLY point cloud of surface voxels.
    Carve {
        session: PathBuf,
        /// Frameset index (0-based, as `voxcap info` counts them).
        #[arg(long)]
        frame: usize,
        /// Voxel size, mm (default: the config's).
        #[arg(long)]
        voxel_mm: Option<f64>,
        /// Silhouette and carving settings (default: the embedded config; the rig is the session's).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a poses JSONL file (from `replay --poses` or the daemon) to BVH, C3D or TRC.
    Export {
        poses: PathBuf,
        /// `bvh`, `c3d`, `trc` or `jsonl`.
        #[arg(long, value_parser = parse_format)]
        format: voxcap_core::config::FileFormat,
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_format(s: &str) -> Result<voxcap_core::config::FileFormat, String> {
    use voxcap_core::config::FileFormat::*;
    Ok(match s {
        "bvh" => Bvh,
        "c3d" => C3d,
        "trc" => Trc,
        "jsonl" => Jsonl,
        other => return Err(format!("\"{other}\": expected bvh, c3d, trc or jsonl")),
    })
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("VOXCAP_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("voxcap: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Check { config, session } => {
            if let Some(dir) = session {
                let r = voxcap::info::check_session(&dir)?;
                print!("{}", r.info.to_text());
                println!(
                    "ok: {} frames and {} truth records read, every checksum matches",
                    r.frames_read, r.truth_records
                );
                return Ok(ExitCode::SUCCESS);
            }
            let cfg = match &config {
                Some(p) => Config::load(p)?,
                None => Config::embedded(),
            };
            print!("{}", cfg.summary());
            println!("ok");
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Replay {
            session,
            config,
            fast,
            poses,
            report,
            skip_s,
            save_profile,
            serve,
            wait_clients,
            linger_s,
        } => {
            let cfg = match &config {
                Some(p) => Config::load(p)?,
                None => Config::embedded(),
            };
            let profile = match &cfg.raw.track.profile {
                Some(p) => Some(voxcap::body::BodyProfile::load(p).map_err(anyhow::Error::msg)?),
                None => None,
            };
            let outputs = match serve {
                None => None,
                Some(addr) => {
                    let http = match addr.as_str() {
                        "config" => cfg.raw.http.listen,
                        a => Some(a.parse().map_err(|e| anyhow::anyhow!("--serve {a}: {e}"))?),
                    };
                    let rig = voxcap_core::session::SessionReader::open(&session)?
                        .rig()
                        .clone();
                    let hello = voxcap::output::Hello::new(&rig, &cfg.volume);
                    let o = voxcap::output::Outputs::start(&cfg.raw.outputs, http, &hello)?;
                    if let Some(a) = o.http {
                        eprintln!("voxcap: viewer at http://{a}/ · poses at ws://{a}/ws");
                    }
                    if let Some(a) = o.websocket {
                        eprintln!("voxcap: poses at ws://{a}/");
                    }
                    o.wait_for_clients(wait_clients, std::time::Duration::from_secs(60))?;
                    Some(o)
                }
            };
            let opts = voxcap::replay::ReplayOptions {
                fast,
                poses,
                report,
                skip_s,
                profile,
                bus: outputs.as_ref().map(|o| o.bus.clone()),
                files: cfg.raw.outputs.files.clone(),
            };
            let result = voxcap::replay::replay(&session, &cfg, &opts);
            drop(opts);
            if let Some(o) = outputs {
                o.finish(std::time::Duration::from_secs_f64(linger_s.max(0.0)));
            }
            let r = result?;
            if let Some(path) = &save_profile {
                let p = r.profile.as_ref().ok_or_else(|| {
                    anyhow::anyhow!(
                        "no T-pose was found in {}: no profile to save",
                        session.display()
                    )
                })?;
                p.save(path)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            }
            println!("{}", serde_json::to_string_pretty(&r)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Run {
            config,
            http,
            seconds,
        } => {
            let cfg = match &config {
                Some(p) => Config::load(p)?,
                None => Config::embedded(),
            };
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            let opts = voxcap::daemon::RunOptions { http, seconds };
            let report = rt.block_on(voxcap::daemon::run(&cfg, &opts, shutdown_signal()))?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Record {
            config,
            out,
            seconds,
            framesets,
        } => {
            let cfg = Config::load(&config)?;
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            let opts = voxcap::record::RecordOptions {
                out,
                seconds,
                framesets,
            };
            let report = rt.block_on(voxcap::record::record(&cfg, &opts, shutdown_signal()))?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(if let Some(e) = &report.error {
                eprintln!(
                    "voxcap: recording stopped ({}): {e}; the {} framesets before it are in {}",
                    report.stopped_by, report.framesets_written, report.session
                );
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Cmd::Carve {
            session,
            frame,
            voxel_mm,
            config,
            out,
        } => {
            let cfg = match &config {
                Some(p) => Config::load(p)?,
                None => Config::embedded(),
            };
            let r = voxcap_core::session::SessionReader::open(&session)?;
            anyhow::ensure!(
                frame < r.len(),
                "--frame {frame}: the session has framesets 0..{}",
                r.len()
            );
            let mut volume = cfg.volume;
            if let Some(v) = voxel_mm {
                volume = voxcap_core::config::Volume::validate(
                    &voxcap_core::config::RawVolume {
                        min_mm: volume.min_mm.to_array(),
                        max_mm: volume.max_mm.to_array(),
                        voxel_mm: v,
                    },
                    std::path::Path::new("--voxel-mm"),
                )?;
            }
            let bg = voxcap::reconstruct::background_from_session(&r, &cfg.raw.silhouette)?;
            let mut rec = voxcap::reconstruct::Reconstructor::new(
                r.rig(),
                &volume,
                &cfg.raw.silhouette,
                &cfg.raw.carve,
                bg,
            )?;
            let n = r.rig().cameras.len();
            let (mut scratch, mut bufs) = (Vec::new(), vec![Vec::new(); n]);
            let mut present = vec![false; n];
            for (c, b) in bufs.iter_mut().enumerate() {
                present[c] = r.read_frame(frame, c as u16, &mut scratch, b)?;
            }
            let frames: Vec<Option<&[u8]>> = bufs
                .iter()
                .zip(&present)
                .map(|(b, p)| p.then_some(b.as_slice()))
                .collect();
            rec.process(&frames)?;
            let hull = &rec.hull;
            anyhow::ensure!(
                hull.surface_count() > 0,
                "frameset {frame}: the hull is empty (no foreground in some camera; is the person in view?)"
            );
            let pulse = r.frameset(frame).pulse;
            voxcap::carve::ply::write_ply(
                &out,
                &hull.surface_mm,
                &format!(
                    "voxcap surface voxels, {} pulse {pulse}, {} mm voxels",
                    session.display(),
                    volume.voxel_mm
                ),
            )?;
            println!(
                "wrote {}: {} surface voxels ({} occupied) at {} mm; silhouettes {:.1} ms, carve {:.1} ms",
                out.display(),
                hull.surface_count(),
                hull.occupied,
                volume.voxel_mm,
                rec.timing.silhouette_ms,
                rec.timing.carve_ms
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Export { poses, format, out } => {
            let s = voxcap::export::export(&poses, format, &out)?;
            println!(
                "wrote {}: {} frames at {:.3} Hz ({} gap frames: pulses without a pose)",
                out.display(),
                s.frames,
                s.rate_hz,
                s.gaps
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Info { session, json } => {
            let r = voxcap_core::session::SessionReader::open(&session)?;
            let info = voxcap::info::info(&r);
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{}", info.to_text());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
}
