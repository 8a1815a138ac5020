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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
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
