//! The `piezo-lab` command line (API.md "Command line").

use anyhow::Context;
use clap::{Parser, Subcommand};
use piezo_lab::exec::Executor;
use piezo_lab::experiment::execute::{execute, prepare, RunError};
use piezo_lab::experiment::figures;
use piezo_lab::instrument::{Instrument, PlantUri};
use piezo_lab::report;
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
        /// sim:paper, sim:nominal or udp://HOST:PORT[?timeout_ms=N].
        #[arg(long, default_value = "sim:paper")]
        plant: String,
    },
    /// The simulated plant on its own 20 kHz clock behind the UDP protocol (docs/HARDWARE.md).
    SimTarget {
        /// Address to listen on (e.g. 127.0.0.1:5555).
        #[arg(long)]
        listen: String,
        /// sim:paper or sim:nominal.
        #[arg(long, default_value = "sim:paper")]
        plant: String,
        /// Go to the safe output when the host sends no command for this long (ms).
        #[arg(long, default_value_t = piezo_lab::rt::udp::protocol::DEFAULT_HOST_TIMEOUT_MS)]
        host_timeout_ms: u32,
    },
    /// Measure the realtime loop: period error, missed deadlines, highest rate sustained.
    BenchRt {
        /// Loop rate (Hz).
        #[arg(long, default_value_t = 20_000.0)]
        rate: f64,
        /// Duration of the main run (s).
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// sleep, sleep-spin or spin.
        #[arg(long, default_value = "spin")]
        policy: String,
        /// Ask for SCHED_FIFO.
        #[arg(long)]
        fifo: bool,
        /// Skip the highest-rate sweep after the main run.
        #[arg(long)]
        no_sweep: bool,
    },
    /// Reproduce the paper: identify the plant, run every experiment of the paper, a
    /// controller comparison and a robustness study; write report.html, report.md,
    /// report.json and the figures; print the JSON summary.
    Reproduce {
        /// Directory of the report.
        #[arg(long, default_value = "piezo-lab-report")]
        out: PathBuf,
        /// Creep window of the long experiments (s); the paper's is 600.
        #[arg(long, default_value_t = 600.0)]
        creep_s: f64,
        /// Worker threads (the results do not depend on it).
        #[arg(long, default_value_t = 2)]
        threads: usize,
    },
    /// The instrument: experiment executor, HTTP server, telemetry and the panel.
    Serve {
        /// sim:paper, sim:nominal or udp://HOST:PORT[?timeout_ms=N].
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
        /// Missed deadlines within one second of loop time that stop a realtime run with a
        /// fault (RELIABILITY.md 6); default: a tenth of the rate (2000 at 20 kHz).
        #[arg(long)]
        overrun_limit: Option<u64>,
    },
}

fn sim_target(listen: &str, plant: &str, host_timeout_ms: u32) -> anyhow::Result<()> {
    let model = match PlantUri::parse(plant).map_err(anyhow::Error::msg)? {
        PlantUri::Sim(p) => piezo_lab::rt::backend::preset_model(p),
        PlantUri::Udp(_) => anyhow::bail!("--plant must be sim:paper or sim:nominal"),
    };
    anyhow::ensure!(
        (1..=1000).contains(&host_timeout_ms),
        "--host-timeout-ms must be 1 to 1000 ms, got {host_timeout_ms}"
    );
    piezo_lab::rt::udp::target::serve(listen, model, host_timeout_ms).context("sim-target")
}

fn bench_rt(rate: f64, seconds: f64, policy: &str, fifo: bool, sweep: bool) -> anyhow::Result<()> {
    let policy = piezo_lab::rt::Policy::parse(policy).map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        (1.0..=100_000.0).contains(&rate),
        "--rate must be 1 to 100000 Hz"
    );
    let report = piezo_lab::rt::bench::bench(rate, seconds, policy, fifo, sweep);
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn reproduce(out: PathBuf, creep_s: f64, threads: usize) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1.0..=3600.0).contains(&creep_s),
        "--creep-s must lie between 1 and 3600 s, got {creep_s}"
    );
    let inst = Instrument::new(PlantUri::Sim(piezo_lab::spec::PlantName::Paper));
    let config = report::ReportConfig {
        creep_s,
        threads: threads.max(1),
        ..report::ReportConfig::default()
    };
    let progress = |f: f64, what: &str| eprintln!("[{:5.1} %] {what}", f * 100.0);
    let rep = report::reproduce_with(&inst, &out, &config, &progress)?;
    eprintln!(
        "piezo-lab: report written to {} in {:.1} s",
        out.join("report.html").display(),
        rep.wall_time_s
    );
    println!(
        "{}",
        serde_json::to_string_pretty(&report::summary_json(&rep))?
    );
    Ok(())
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

fn serve(config: ServeConfig, plant: &str, overrun_limit: Option<u64>) -> anyhow::Result<()> {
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
    let mut rt_config = piezo_lab::rt::RtConfig::realtime();
    if let Some(limit) = overrun_limit {
        let mut safety = piezo_lab::rt::safety::SafetyConfig::for_instrument(
            inst.displacement_limit_um,
            inst.sample_rate_hz,
        );
        safety.overrun_limit = limit;
        rt_config.safety = Some(safety);
    }
    let exec: Arc<dyn Executor> = piezo_lab::rt::RtExecutor::start(inst.clone(), rt_config)
        .map_err(|e| anyhow::anyhow!("starting the realtime worker: {e}"))?;
    rt.block_on(async { piezo_lab::web::serve::serve(config, inst, exec).await })?;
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
            overrun_limit,
        } => {
            let config = ServeConfig {
                bind,
                data_dir,
                token,
                allow_hosts,
            };
            match serve(config, &plant, overrun_limit) {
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
        Command::SimTarget {
            listen,
            plant,
            host_timeout_ms,
        } => exit_code(sim_target(&listen, &plant, host_timeout_ms)),
        Command::BenchRt {
            rate,
            seconds,
            policy,
            fifo,
            no_sweep,
        } => exit_code(bench_rt(rate, seconds, &policy, fifo, !no_sweep)),
        Command::Reproduce {
            out,
            creep_s,
            threads,
        } => exit_code(reproduce(out, creep_s, threads)),
    }
}

fn exit_code(r: anyhow::Result<()>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("piezo-lab: {e:#}");
            ExitCode::from(1)
        }
    }
}
