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
    /// A simulated Braid triggerbox on a pty linked at PATH; each pulse goes
    /// down the trigger wire to the listed fake GigE cameras and UDP targets.
    Triggerbox {
        /// Where to link the pty's device node (e.g. /tmp/voxcap/ttyTB).
        #[arg(long)]
        link: PathBuf,
        /// Start pulsing at this rate without waiting for a host.
        #[arg(long)]
        rate: Option<f64>,
        /// Fake GigE cameras to trigger: serials (VXC01, …) or addresses.
        #[arg(long, value_delimiter = ',')]
        gige: Vec<String>,
        /// Further wire targets (host:port), e.g. voxcap's virtual cameras.
        #[arg(long, value_delimiter = ',')]
        wire: Vec<std::net::SocketAddr>,
        /// Scheduled faults: garbage@T:BYTES, stall@T:MS, reset@T, unplug@T:MS (T in seconds).
        #[arg(long = "fault")]
        faults: Vec<String>,
        /// Probability that a reply byte is dropped.
        #[arg(long, default_value_t = 0.0)]
        drop_ratio: f64,
        /// Probability that a reply byte is garbled.
        #[arg(long, default_value_t = 0.0)]
        garble_ratio: f64,
        /// Firmware version to report.
        #[arg(long, default_value_t = 14)]
        firmware: u8,
    },
    /// Start N fake GigE Vision cameras (Aravis's fake camera) on loopback
    /// addresses of their own, each in its own process; print their ids.
    FakeGige {
        #[arg(long, default_value_t = 1)]
        count: usize,
        /// Index of the first camera (VXC01 at 127.0.0.2 is index 0).
        #[arg(long, default_value_t = 0)]
        first: usize,
        /// Run one camera in this process (what each child does).
        #[arg(long, hide = true)]
        single: Option<usize>,
        /// Probability that the camera drops a stream packet (packet loss on the wire).
        #[arg(long, default_value_t = 0.0)]
        lost_packet_ratio: f64,
    },
    /// Start every simulated device a voxcap config names (its fake GigE
    /// cameras, its triggerbox at `trigger.device`) until SIGINT/SIGTERM.
    Room {
        #[arg(long)]
        config: PathBuf,
        /// Scheduled triggerbox faults, as for `simcams triggerbox`.
        #[arg(long = "fault")]
        faults: Vec<String>,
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
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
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

/// Blocks until SIGINT or SIGTERM.
fn wait_for_signal() -> anyhow::Result<()> {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    set.thread_block()?;
    set.wait()?;
    Ok(())
}

/// Blocks SIGINT/SIGTERM in this thread before any other starts, so that
/// `wait_for_signal` receives them.
fn block_signals() -> anyhow::Result<()> {
    use nix::sys::signal::{SigSet, Signal};
    let mut set = SigSet::empty();
    set.add(Signal::SIGINT);
    set.add(Signal::SIGTERM);
    set.thread_block()?;
    Ok(())
}

/// A fake camera's wire target: a serial `VXCnn` or an IPv4 address.
fn gige_target(s: &str) -> anyhow::Result<std::net::SocketAddr> {
    let port = 3957;
    if let Ok(a) = s.parse::<std::net::Ipv4Addr>() {
        return Ok((a, port).into());
    }
    let n: usize = s
        .strip_prefix("VXC")
        .and_then(|d| d.parse().ok())
        .filter(|n| (1..=250).contains(n))
        .ok_or_else(|| anyhow::anyhow!("--gige {s:?}: expected a fake camera serial VXC01..VXC250 (as `simcams fake-gige` names them) or an IPv4 address"))?;
    Ok((std::net::Ipv4Addr::new(127, 0, 0, 1 + n as u8), port).into())
}

fn run_triggerbox(opts: simcams::triggerbox::DeviceOptions) -> anyhow::Result<()> {
    block_signals()?;
    let link = opts.link.clone();
    let dev = simcams::triggerbox::SimTriggerbox::start(opts)?;
    println!("triggerbox on {}", link.display());
    println!("ready");
    use std::io::Write;
    std::io::stdout().flush()?;
    wait_for_signal()?;
    let pulses = dev.stats.pulses.load(std::sync::atomic::Ordering::Relaxed);
    dev.stop()?;
    eprintln!("simcams triggerbox: stopped after {pulses} pulses");
    Ok(())
}

#[cfg(feature = "gige")]
fn run_fake_gige(
    count: usize,
    first: usize,
    single: Option<usize>,
    lost: f64,
) -> anyhow::Result<()> {
    use std::io::Write;
    block_signals()?;
    if !(0.0..=1.0).contains(&lost) {
        anyhow::bail!("--lost-packet-ratio {lost}: expected a probability from 0 to 1");
    }
    if let Some(i) = single {
        let (serial, addr) = simcams::fakegige::nth(i);
        let cam = simcams::fakegige::FakeGige::start(&serial, addr)?;
        cam.set_lost_packet_ratio(lost);
        println!("{} {} {}", cam.serial, cam.device_id(), cam.address);
        std::io::stdout().flush()?;
        wait_for_signal()?;
        eprintln!(
            "{}: {} triggers taken",
            cam.serial,
            cam.triggers.load(std::sync::atomic::Ordering::Relaxed)
        );
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    let mut children = Vec::new();
    for i in first..first + count {
        let (serial, addr) = simcams::fakegige::nth(i);
        simcams::fakegige::ensure_loopback_address(addr)?;
        let child = std::process::Command::new(&exe)
            .args(["fake-gige", "--single", &i.to_string()])
            .args(["--lost-packet-ratio", &lost.to_string()])
            .stdout(std::process::Stdio::null())
            .spawn()?;
        children.push((serial, addr, child));
    }
    // Wait until every camera answers discovery.
    let ar = aravis::Aravis::initialize().map_err(|e| anyhow::anyhow!("{e}"))?;
    let t0 = std::time::Instant::now();
    loop {
        let found: Vec<String> = ar
            .get_device_list()
            .iter()
            .map(|d| d.id.to_string_lossy().into_owned())
            .collect();
        let missing: Vec<String> = children
            .iter()
            .map(|c| c.0.clone())
            .filter(|s| !found.iter().any(|f| f.ends_with(s.as_str())))
            .collect();
        if missing.is_empty() {
            break;
        }
        if t0.elapsed().as_secs() > 15 {
            for (_, _, c) in &mut children {
                let _ = c.kill();
            }
            anyhow::bail!("fake cameras not discoverable after 15 s: {missing:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    for (serial, addr, c) in &children {
        println!("{serial} Aravis-Fake-{serial} {addr} pid {}", c.id());
    }
    println!("ready");
    std::io::stdout().flush()?;
    wait_for_signal()?;
    for (_, _, c) in &mut children {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(c.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    for (_, _, c) in &mut children {
        let _ = c.wait();
    }
    Ok(())
}

#[cfg(not(feature = "gige"))]
fn run_fake_gige(
    _count: usize,
    _first: usize,
    _single: Option<usize>,
    _lost: f64,
) -> anyhow::Result<()> {
    anyhow::bail!(
        "fake GigE cameras need Aravis: rebuild simcams with `--features gige` (and libaravis-dev installed)"
    )
}

fn run_room(config: &std::path::Path, faults: &[String]) -> anyhow::Result<()> {
    use std::io::Write;
    let cfg = voxcap_core::config::Config::load(config)?;
    let sim = cfg.raw.simulate.clone().ok_or_else(|| {
        anyhow::anyhow!(
            "{}: no [simulate] section: nothing to start",
            config.display()
        )
    })?;
    block_signals()?;
    #[cfg(feature = "gige")]
    let mut cams = Vec::new();
    let mut wire: Vec<std::net::SocketAddr> = Vec::new();
    #[cfg(not(feature = "gige"))]
    if let Some(fg) = sim.fake_gige.first() {
        anyhow::bail!(
            "{}: simulate.fake_gige {:?} needs Aravis: rebuild simcams with `--features gige`",
            config.display(),
            fg.serial
        );
    }
    for fg in &sim.fake_gige {
        #[cfg(feature = "gige")]
        {
            let c = simcams::fakegige::FakeGige::start(&fg.serial, fg.address)?;
            println!("fake camera {} at {}", c.device_id(), c.address);
            cams.push(c);
        }
        wire.push((fg.address, 3957).into());
    }
    if cfg.raw.acquisition.backend == voxcap_core::config::Backend::Sim {
        wire.push(sim.wire);
    }
    let dev = if sim.triggerbox {
        let link = cfg.raw.trigger.device.clone().ok_or_else(|| {
            anyhow::anyhow!(
                "{}: simulate.triggerbox needs trigger.device",
                config.display()
            )
        })?;
        let mut o = simcams::triggerbox::DeviceOptions::new(link.clone());
        o.wire = wire;
        o.faults = faults
            .iter()
            .map(|f| simcams::triggerbox::Fault::parse(f).map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?;
        println!("triggerbox on {}", link.display());
        Some(simcams::triggerbox::SimTriggerbox::start(o)?)
    } else {
        None
    };
    println!("ready");
    std::io::stdout().flush()?;
    wait_for_signal()?;
    if let Some(d) = dev {
        d.stop()?;
    }
    #[cfg(feature = "gige")]
    for c in &cams {
        println!(
            "{}: {} triggers taken",
            c.serial,
            c.triggers.load(std::sync::atomic::Ordering::Relaxed)
        );
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Triggerbox {
            link,
            rate,
            gige,
            wire,
            faults,
            drop_ratio,
            garble_ratio,
            firmware,
        } => {
            let mut o = simcams::triggerbox::DeviceOptions::new(link);
            o.autostart_hz = rate;
            o.wire = wire;
            for g in &gige {
                o.wire.push(gige_target(g)?);
            }
            o.faults = faults
                .iter()
                .map(|f| simcams::triggerbox::Fault::parse(f).map_err(anyhow::Error::msg))
                .collect::<anyhow::Result<_>>()?;
            o.drop_ratio = drop_ratio;
            o.garble_ratio = garble_ratio;
            o.version = firmware;
            run_triggerbox(o)
        }
        Cmd::FakeGige {
            count,
            first,
            single,
            lost_packet_ratio,
        } => run_fake_gige(count, first, single, lost_packet_ratio),
        Cmd::Room { config, faults } => run_room(&config, &faults),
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
