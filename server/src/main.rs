//! The `piezo-lab` command line (API.md "Command line").

use anyhow::Context;
use clap::{Parser, Subcommand};
use piezo_lab::exec::{Executor, ThreadExecutor};
use piezo_lab::experiment::execute::{execute, prepare, RunError};
use piezo_lab::experiment::figures;
use piezo_lab::instrument::{Instrument, PlantUri};
use piezo_lab::web::serve::ServeConfig;
use std::io::Read;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "piezo-lab",
    version,
    about = "NR-IMC piezo cantilever instrument"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one experiment headless and print its result JSON.
    Run {
        /// The spec (JSON file), or - for standard input.
        spec: String,
        /// Also write data.csv and figure.svg (and figure.png, result.json) here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// sim:paper, sim:nominal or udp://HOST:PORT.
        #[arg(long, default_value = "sim:paper")]
        plant: String,
    },
    /// The instrument: experiment executor, HTTP server, telemetry and the panel.
    Serve {
        /// sim:paper, sim:nominal or udp://HOST:PORT.
        #[arg(long, default_value = "sim:paper")]
        plant: String,
        /// Where to listen; anything but loopback needs a token.
        #[arg(long, default_value = "127.0.0.1:8080")]
        bind: std::net::SocketAddr,
        /// Results, metrics, models (SQLite) and recordings.
        #[arg(long, default_value = "./piezo-lab-data")]
        data_dir: PathBuf,
        /// The access token (default: $PIEZO_LAB_TOKEN, else a random one).
        #[arg(long, env = "PIEZO_LAB_TOKEN", hide_env_values = true)]
        token: Option<String>,
        /// Another name this server answers to in the Host header (repeatable).
        #[arg(long = "allow-host")]
        allow_hosts: Vec<String>,
    },
}

fn read_spec(path: &str) -> anyhow::Result<String> {
    let mut s = String::new();
    if path == "-" {
        std::io::stdin()
            .read_to_string(&mut s)
            .context("reading the spec from standard input")?;
    } else {
        s = std::fs::read_to_string(path).with_context(|| format!("reading the spec {path}"))?;
    }
    Ok(s)
}

fn run(spec_path: &str, out: Option<PathBuf>, plant: &str) -> Result<(), RunError> {
    let fail = |e: anyhow::Error| RunError::Failed(format!("{e:#}"));
    let plant = PlantUri::parse(plant).map_err(|e| RunError::Failed(format!("--plant: {e}")))?;
    let inst = Instrument::new(plant);
    let text = read_spec(spec_path).map_err(fail)?;
    let program = prepare(&text, &inst)?;
    let (result, rec) = execute(program.clone(), &inst)?;
    if let Some(dir) = out {
        figures::write_outputs(&dir, &program, &result, &rec).map_err(fail)?;
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&result).expect("results serialise")
    );
    Ok(())
}

fn serve(config: ServeConfig, plant: &str) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=warn".into()),
        )
        .init();
    let plant = PlantUri::parse(plant).map_err(|e| anyhow::anyhow!("--plant: {e}"))?;
    let inst = Instrument::new(plant);
    let rt = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    rt.block_on(async {
        let exec: Arc<dyn Executor> = ThreadExecutor::start(inst.clone());
        piezo_lab::web::serve::serve(config, inst, exec).await
    })?;
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve {
            plant,
            bind,
            data_dir,
            token,
            allow_hosts,
        } => {
            let config = ServeConfig {
                bind,
                data_dir,
                token,
                allow_hosts,
            };
            match serve(config, &plant) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("piezo-lab: {e:#}");
                    ExitCode::from(1)
                }
            }
        }
        Command::Run { spec, out, plant } => match run(&spec, out, &plant) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e @ RunError::Spec(_)) => {
                eprintln!("piezo-lab: {e}");
                ExitCode::from(2)
            }
            Err(e) => {
                eprintln!("piezo-lab: {e}");
                ExitCode::from(1)
            }
        },
    }
}
