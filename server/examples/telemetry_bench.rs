//! Benchmark of issue 4: 20 telemetry clients at the default rate against the realtime
//! worker. Starts the release binary (`piezo-lab serve`), then runs alternating rounds — a
//! realtime experiment with 0 WebSocket clients, then the same with N clients connected at
//! the default rate (50 frames/s of 200 buckets) — so that both conditions see the same
//! machine load. Prints per round and summed: the experiment's `timing` (missed deadlines,
//! period error p99/max, dropped samples) and, per client, frames received, lost (sequence
//! gaps plus `lost` messages) and expected.
//!
//!     cargo build --release -p piezo-lab --example telemetry_bench
//!     $CARGO_TARGET_DIR/release/examples/telemetry_bench [--rounds 5] [--clients 20] \
//!         [--seconds 4] [--bin PATH] [--client-cpu 0] [--overrun-limit N]
//!
//! The benchmark's own clients run pinned to `--client-cpu` (default 0; `-1`: not pinned),
//! away from the worker's CPU (the last one), so that what is measured is the server's cost
//! of serving them, not this program's JSON parsing on the worker's core. A run that the
//! overrun limit stops (more than 2000 missed deadlines in a second, RELIABILITY.md 6) is
//! reported as such, the fault reset, and the rounds go on; `--overrun-limit N` passes a
//! higher limit to `serve` so that runs on a loaded machine complete and can be compared. Results are
//! printed as a table and as one JSON line (`summary:`).

use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{client::IntoClientRequest, Message};

const TOKEN: &str = "bench-token-0123456789";
/// Samples per frame at the default 50 frames/s on the 20 kHz loop.
const SAMPLES_PER_FRAME: u64 = 400;

struct Args {
    rounds: usize,
    clients: usize,
    seconds: u32,
    bin: PathBuf,
    client_cpu: i64,
    overrun_limit: Option<u64>,
}

fn args() -> Args {
    let target = std::env::var("CARGO_TARGET_DIR").unwrap_or_else(|_| "target".into());
    let mut a = Args {
        rounds: 5,
        clients: 20,
        seconds: 4,
        bin: PathBuf::from(target).join("release").join("piezo-lab"),
        client_cpu: 0,
        overrun_limit: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let v = it.next().unwrap_or_else(|| panic!("{k} needs a value"));
        match k.as_str() {
            "--rounds" => a.rounds = v.parse().expect("--rounds N"),
            "--clients" => a.clients = v.parse().expect("--clients N"),
            "--seconds" => a.seconds = v.parse().expect("--seconds S (whole seconds)"),
            "--bin" => a.bin = PathBuf::from(v),
            "--client-cpu" => a.client_cpu = v.parse().expect("--client-cpu N"),
            "--overrun-limit" => a.overrun_limit = Some(v.parse().expect("--overrun-limit N")),
            _ => panic!("unknown option {k}"),
        }
    }
    assert!(
        a.rounds >= 1 && a.seconds >= 1,
        "--rounds and --seconds ≥ 1"
    );
    a
}

struct Server {
    child: Child,
    addr: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_server(bin: &PathBuf, dir: &std::path::Path, overrun_limit: Option<u64>) -> Server {
    let mut cmd = Command::new(bin);
    cmd.args([
        "serve",
        "--bind",
        "127.0.0.1:0",
        "--token",
        TOKEN,
        "--data-dir",
    ])
    .arg(dir);
    if let Some(n) = overrun_limit {
        cmd.args(["--overrun-limit", &n.to_string()]);
    }
    let mut child = cmd
        .env_remove("PIEZO_LAB_TOKEN")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("start {}: {e}", bin.display()));
    let mut lines = BufReader::new(child.stdout.take().expect("piped")).lines();
    let mut addr = None;
    for line in lines.by_ref().take(10) {
        let line = line.expect("server stdout");
        if let Some(a) = line.strip_prefix("piezo-lab: serving on http://") {
            addr = Some(a.trim().to_string());
            break;
        }
    }
    std::thread::spawn(move || for _ in lines {});
    Server {
        child,
        addr: addr.expect("the server printed its address"),
    }
}

#[derive(Deserialize)]
struct Msg {
    #[serde(rename = "type")]
    kind: String,
    seq: Option<u64>,
    frames: Option<u64>,
    status: Option<MsgStatus>,
}

#[derive(Deserialize)]
struct MsgStatus {
    experiment: Option<String>,
}

/// What one client saw of one experiment.
#[derive(Debug, Default, Clone)]
struct ClientCount {
    /// Frames whose status names the experiment.
    frames: u64,
    /// Frames missing between consecutive sequence numbers.
    seq_gaps: u64,
    /// Frames the server said this client lost.
    lost: u64,
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(addr: &str) -> Ws {
    let url = format!("ws://{addr}/api/telemetry?token={TOKEN}");
    let mut req = url.into_client_request().expect("request");
    req.headers_mut().insert(
        "sec-websocket-protocol",
        "piezo-lab.v1".parse().expect("header"),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(req)
        .await
        .expect("telemetry connects");
    // The snapshot first.
    loop {
        match ws.next().await {
            Some(Ok(Message::Text(t))) => {
                let m: Msg = serde_json::from_str(&t).expect("JSON");
                assert_eq!(m.kind, "snapshot");
                break;
            }
            Some(Ok(_)) => continue,
            other => panic!("no snapshot: {other:?}"),
        }
    }
    ws
}

/// Count the frames of experiment `id` until `expected` frames are in, or `stop` fires
/// (then a grace period lets late frames arrive).
async fn count(
    mut ws: Ws,
    id: tokio::sync::watch::Receiver<Option<String>>,
    expected: u64,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> ClientCount {
    let mut c = ClientCount::default();
    let mut last_seq: Option<u64> = None;
    let mut deadline: Option<tokio::time::Instant> = None;
    loop {
        let until =
            deadline.unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            m = ws.next() => {
                let Some(Ok(Message::Text(t))) = m else {
                    if matches!(m, Some(Ok(_))) { continue; }
                    break;
                };
                let m: Msg = serde_json::from_str(&t).expect("JSON");
                match m.kind.as_str() {
                    "frame" => {
                        let seq = m.seq.expect("frames carry seq");
                        let ours = {
                            let want = id.borrow();
                            want.is_some()
                                && m.status.as_ref().and_then(|s| s.experiment.as_ref()) == want.as_ref()
                        };
                        if ours {
                            if let Some(l) = last_seq {
                                c.seq_gaps += seq.saturating_sub(l + 1);
                            }
                            last_seq = Some(seq);
                            c.frames += 1;
                            if c.frames >= expected {
                                break;
                            }
                        }
                    }
                    "lost" => c.lost += m.frames.unwrap_or(0),
                    _ => {}
                }
            }
            _ = stop.changed(), if deadline.is_none() => {
                deadline = Some(tokio::time::Instant::now() + Duration::from_secs(2));
            }
            _ = tokio::time::sleep_until(until), if deadline.is_some() => break,
        }
    }
    let _ = ws.close(None).await;
    c
}

#[derive(Debug, Clone)]
struct Round {
    clients: usize,
    overruns: u64,
    p99_us: f64,
    max_us: f64,
    dropped: u64,
    wall_s: f64,
    /// Ticks run (fewer than planned when a safety stop ended the run).
    ticks: u64,
    /// The reason, when the run was stopped (the overrun limit of RELIABILITY.md 6).
    fault: Option<String>,
    per_client: Vec<ClientCount>,
    expected: u64,
}

async fn round(
    http: &reqwest::Client,
    addr: &str,
    clients: usize,
    seconds: u32,
    seed: u64,
) -> Round {
    // A closed-loop sine of whole cycles: `seconds` s of plant time, 20000·seconds ticks.
    let spec = json!({"kind": "sine", "loop": "closed", "amplitude": 5.0, "offset": 10.0,
        "frequency_hz": 1.0, "cycles": seconds, "pace": "realtime", "seed": seed});
    let expected = 20_000 * seconds as u64 / SAMPLES_PER_FRAME;
    let (id_tx, id_rx) = tokio::sync::watch::channel(None::<String>);
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let ws = connect(addr).await;
        tasks.push(tokio::spawn(count(
            ws,
            id_rx.clone(),
            expected,
            stop_rx.clone(),
        )));
    }
    let auth = format!("Bearer {TOKEN}");
    let r: Value = http
        .post(format!("http://{addr}/api/experiments"))
        .header("authorization", &auth)
        .json(&spec)
        .send()
        .await
        .expect("submit")
        .json()
        .await
        .expect("submit JSON");
    let id = r["id"]
        .as_str()
        .unwrap_or_else(|| panic!("refused: {r}"))
        .to_string();
    id_tx.send_replace(Some(id.clone()));
    let t0 = Instant::now();
    let result = loop {
        tokio::time::sleep(Duration::from_millis(250)).await;
        let r: Value = http
            .get(format!("http://{addr}/api/experiments/{id}"))
            .header("authorization", &auth)
            .send()
            .await
            .expect("get")
            .json()
            .await
            .expect("get JSON");
        match r["state"].as_str() {
            Some("done") | Some("failed") => break r,
            Some("cancelled") => panic!("the experiment was cancelled: {r}"),
            _ => assert!(
                t0.elapsed() < Duration::from_secs(120 + 2 * seconds as u64),
                "stuck: {r}"
            ),
        }
    };
    stop_tx.send_replace(true);
    let fault = result["error"].as_str().map(String::from);
    if fault.is_some() {
        // A safety stop (e.g. the overrun limit) latches a fault: clear it for the next round.
        let r = http
            .post(format!("http://{addr}/api/reset"))
            .header("authorization", &auth)
            .send()
            .await
            .expect("reset");
        assert!(r.status().is_success(), "reset: {}", r.status());
    }
    let mut per_client = Vec::new();
    for t in tasks {
        per_client.push(t.await.expect("client task"));
    }
    let t = &result["timing"];
    Round {
        clients,
        overruns: t["overruns"].as_u64().expect("timing.overruns"),
        p99_us: t["period_error_p99_us"].as_f64().expect("p99"),
        max_us: t["period_error_max_us"].as_f64().expect("max"),
        dropped: t["dropped_samples"].as_u64().expect("dropped"),
        wall_s: result["wall_time_s"].as_f64().unwrap_or(f64::NAN),
        ticks: result["samples"].as_u64().unwrap_or(0),
        fault,
        per_client,
        // A run stopped early produces the frames of the ticks it ran.
        expected: if result["state"] == "done" {
            expected
        } else {
            result["samples"].as_u64().unwrap_or(0) / SAMPLES_PER_FRAME
        },
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn summary(rs: &[&Round]) -> Value {
    let f = |v: Vec<f64>| {
        let min = v.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut s = v.clone();
        s.sort_by(|a, b| a.total_cmp(b));
        json!({"min": min, "median": s[s.len() / 2], "max": max, "sum": v.iter().sum::<f64>()})
    };
    let frames: u64 = rs
        .iter()
        .flat_map(|r| r.per_client.iter().map(|c| c.frames))
        .sum();
    let lost: u64 = rs
        .iter()
        .flat_map(|r| r.per_client.iter().map(|c| c.lost + c.seq_gaps))
        .sum();
    let expected: u64 = rs.iter().map(|r| r.expected * r.clients as u64).sum();
    let ticks: u64 = rs.iter().map(|r| r.ticks).sum();
    let missed: u64 = rs.iter().map(|r| r.overruns).sum();
    json!({
        "rounds": rs.len(),
        "stopped_by_a_fault": rs.iter().filter(|r| r.fault.is_some()).count(),
        "ticks": ticks,
        "missed_per_1000_ticks": 1000.0 * missed as f64 / ticks.max(1) as f64,
        "overruns": f(rs.iter().map(|r| r.overruns as f64).collect()),
        "period_error_p99_us": f(rs.iter().map(|r| r.p99_us).collect()),
        "period_error_max_us": f(rs.iter().map(|r| r.max_us).collect()),
        "dropped_samples": rs.iter().map(|r| r.dropped).sum::<u64>(),
        "frames_received": frames, "frames_expected": expected, "frames_lost": lost,
    })
}

fn main() {
    let a = args();
    assert!(
        a.bin.exists(),
        "build it first: {} (cargo build --release -p piezo-lab)",
        a.bin.display()
    );
    if a.client_cpu >= 0 {
        // Threads created later (the runtime's) inherit this thread's affinity.
        let ok = core_affinity::set_for_current(core_affinity::CoreId {
            id: a.client_cpu as usize,
        });
        assert!(ok, "pin the clients to CPU {}", a.client_cpu);
    }
    let dir = std::env::temp_dir().join(format!("piezo-telemetry-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("data dir");
    let server = start_server(&a.bin, &dir, a.overrun_limit);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let started = chrono::Utc::now();
    println!(
        "telemetry_bench: {} rounds × (0 clients, {} clients), {} s realtime closed-loop sine each; \
         clients on CPU {}; overrun limit {}; load average at start {}; {}",
        a.rounds,
        a.clients,
        a.seconds,
        a.client_cpu,
        a.overrun_limit.map_or("default".into(), |n| n.to_string()),
        loadavg(),
        started.to_rfc3339()
    );
    println!(
        "{:>5} {:>7} {:>7} {:>8} {:>9} {:>9} {:>7} {:>7} {:>22} {:>6} {:>6} {:>5}",
        "round",
        "clients",
        "ticks",
        "overruns",
        "p99 µs",
        "max µs",
        "dropped",
        "wall s",
        "frames/client min..max",
        "lost",
        "load1",
        "stop"
    );
    let rounds: Vec<Round> = rt.block_on(async {
        let http = reqwest::Client::new();
        // Warm-up: the first run pays for page faults and lazy initialisation.
        let _ = round(&http, &server.addr, 0, 1, 99).await;
        let mut out = Vec::new();
        for i in 0..a.rounds {
            for n in [0, a.clients] {
                let r = round(&http, &server.addr, n, a.seconds, 1 + i as u64).await;
                let (fmin, fmax) = r
                    .per_client
                    .iter()
                    .fold((u64::MAX, 0), |(lo, hi), c| (lo.min(c.frames), hi.max(c.frames)));
                let lost: u64 = r.per_client.iter().map(|c| c.lost + c.seq_gaps).sum();
                let frames = if n == 0 {
                    "—".to_string()
                } else {
                    format!("{fmin}..{fmax} of {}", r.expected)
                };
                println!(
                    "{:>5} {:>7} {:>7} {:>8} {:>9.1} {:>9.1} {:>7} {:>7.2} {:>22} {:>6} {:>6} {:>5}",
                    i + 1,
                    n,
                    r.ticks,
                    r.overruns,
                    r.p99_us,
                    r.max_us,
                    r.dropped,
                    r.wall_s,
                    frames,
                    lost,
                    loadavg().split(' ').next().unwrap_or("?"),
                    if r.fault.is_some() { "fault" } else { "—" }
                );
                if let Some(f) = &r.fault {
                    println!("      stopped: {f}");
                }
                out.push(r);
            }
        }
        out
    });
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    let none: Vec<&Round> = rounds.iter().filter(|r| r.clients == 0).collect();
    let many: Vec<&Round> = rounds.iter().filter(|r| r.clients > 0).collect();
    let s = json!({
        "started": started.to_rfc3339(), "load_average_end": loadavg(),
        "seconds_per_round": a.seconds, "clients": a.clients, "overrun_limit": a.overrun_limit,
        "no_clients": summary(&none), "with_clients": summary(&many),
    });
    println!("summary: {s}");
}
