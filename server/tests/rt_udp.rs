//! Hardware in the loop over UDP on 127.0.0.1 against a real `piezo-lab sim-target` child
//! process: the step settles as it does in process; killing the target mid-run fails the
//! run within a second with a reason; the target goes safe by itself when the host falls
//! silent; a target that falls silent (SIGSTOP) faults the run within the default few-ms
//! host timeout; a panicking tick makes the watchdog put the target's output at the safe
//! value, and the instrument runs again after a reset; a target stalled for 150 ms trips
//! the overrun limit.
//!
//! Timeouts: the host's timeout on the target (`udp://…?timeout_ms=N`, default 5 ms) and
//! the target's on the host (`sim-target --host-timeout-ms`, default 20 ms) are what real
//! firmware on a dedicated peer meets with a wide margin. Here the target is a process on
//! a shared 2-CPU VM that a parallel build starves for tens of ms, so the tests that are
//! about something else (settling, a killed target, a panic) set both to
//! [`LOADED_VM_TIMEOUT_MS`]; the tests about the timeouts use the defaults.

use piezo_lab::exec::{Executor, ExperimentEvent, InstrumentState};
use piezo_lab::experiment::execute::{execute_with, prepare, RunError};
use piezo_lab::experiment::{ExperimentResult, State};
use piezo_lab::instrument::{Instrument, PlantUri};
use piezo_lab::rt::udp::driver::UdpTarget;
use piezo_lab::rt::udp::protocol::{
    Packet, DEFAULT_TARGET_TIMEOUT_MS, FAULT_HOST_TIMEOUT, MAX_LEN,
};
use piezo_lab::rt::{RtConfig, RtExecutor};
use piezo_lab::spec::PlantName;
use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The tests of this file run one at a time: each runs a 20 kHz target process and a
/// paced worker, and on a 2-CPU machine two of them at once would starve each other.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A `sim-target` child process: its address and the lines it writes on stderr.
struct Target {
    child: Child,
    addr: String,
    log: mpsc::Receiver<String>,
}
impl Drop for Target {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Target {
    /// The next stderr line containing `needle`, within `limit`.
    fn wait_line(&self, needle: &str, limit: Duration) -> String {
        let end = Instant::now() + limit;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.log.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return line,
                Ok(_) => {}
                Err(e) => panic!("no {needle:?} from the target within {limit:?}: {e}"),
            }
        }
    }
}

/// Both timeouts for the tests that are not about them (see the top of the file).
const LOADED_VM_TIMEOUT_MS: u32 = 250;

/// A target with the default host timeout.
fn target() -> Target {
    target_with(&[])
}

/// A target with a host timeout that a starved target process survives.
fn tolerant_target() -> Target {
    target_with(&["--host-timeout-ms", &LOADED_VM_TIMEOUT_MS.to_string()])
}

/// The instrument on `t`, with the host timeout that a starved target survives.
fn tolerant_instrument(t: &Target) -> Instrument {
    let uri = format!("udp://{}?timeout_ms={LOADED_VM_TIMEOUT_MS}", t.addr);
    Instrument::new(PlantUri::parse(&uri).unwrap())
}

fn target_with(extra: &[&str]) -> Target {
    let addr = format!("127.0.0.1:{}", free_port());
    let mut child = Command::new(env!("CARGO_BIN_EXE_piezo-lab"))
        .args(["sim-target", "--listen", &addr, "--plant", "sim:paper"])
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, log) = mpsc::channel();
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("{line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let t = Target { child, addr, log };
    t.wait_line("listening", Duration::from_secs(10));
    t
}

fn tolerant() -> RtConfig {
    let mut cfg = RtConfig::realtime();
    let mut s = piezo_lab::rt::safety::SafetyConfig::for_instrument(40.0, 20_000.0);
    // The overrun limit counts the target's missed deadlines; a target process starved on
    // the loaded VM can miss more than its 10 %. Lifted here; the limit's own test is
    // a_target_that_stalls_trips_the_overrun_limit.
    s.overrun_limit = u64::MAX;
    cfg.safety = Some(s);
    cfg
}

const STEP: &str = r#"{"kind":"step","loop":"closed","amplitude":20,"duration_s":0.5}"#;

fn metric(r: &piezo_lab::experiment::ExperimentResult, m: &str) -> f64 {
    r.metrics[m].as_f64().unwrap()
}

#[test]
fn a_step_over_udp_settles_as_in_process() {
    let _one = serial();
    let t = tolerant_target();
    let hw = tolerant_instrument(&t);
    let (r, rec) = execute_with(prepare(STEP, &hw).unwrap(), &hw, tolerant()).unwrap();
    let sim = Instrument::new(PlantUri::Sim(PlantName::Paper));
    let (f, _) = execute_with(prepare(STEP, &sim).unwrap(), &sim, RtConfig::fast()).unwrap();
    assert!(r.timing.is_some());
    assert_eq!(rec.len() as u64, r.samples);
    // Tolerance argument: on time, the target applies command k at tick k+1 exactly as the
    // in-process loop does (same plant, same seed: identical samples). A late or lost command
    // holds the previous output one period longer, an extra delay in the loop; on this shared
    // VM under load that happens to a few % of the ticks and adds overshoot. So: the same
    // final value (0.2 µm), settled within the 5 % band, within 3× the in-process time.
    assert!(
        (metric(&r, "y_final") - metric(&f, "y_final")).abs() < 0.2,
        "{:?} vs {:?}",
        r.metrics,
        f.metrics
    );
    assert!(
        metric(&r, "settling_time_s") <= 3.0 * metric(&f, "settling_time_s"),
        "{:?} vs {:?}",
        r.metrics,
        f.metrics
    );
}

#[test]
fn killing_the_target_fails_the_run_within_a_second() {
    let _one = serial();
    let mut t = tolerant_target();
    let hw = tolerant_instrument(&t);
    let long = r#"{"kind":"step","loop":"closed","amplitude":20,"duration_s":30}"#;
    let p = prepare(long, &hw).unwrap();
    let run = std::thread::spawn(move || {
        let r = execute_with(p, &hw, tolerant());
        (r, Instant::now())
    });
    std::thread::sleep(Duration::from_millis(700));
    assert!(
        !run.is_finished(),
        "the run ended before the target was killed"
    );
    t.child.kill().unwrap();
    let killed = Instant::now();
    let (r, ended) = run.join().unwrap();
    assert!(ended.duration_since(killed) < Duration::from_secs(1));
    // A killed target falls silent: the silence timeout (here LOADED_VM_TIMEOUT_MS) ends
    // the run, or an I/O error if an ICMP port-unreachable answers a command sent after
    // the kill.
    match r {
        Err(RunError::Failed(m)) => assert!(
            m.contains(&format!("silent for more than {LOADED_VM_TIMEOUT_MS} ms"))
                || m.contains("backend fault: I/O error"),
            "{m}"
        ),
        other => panic!("expected a failure, got {:?}", other.map(|r| r.0.state)),
    }
}

#[test]
fn the_target_goes_safe_when_the_host_falls_silent() {
    let _one = serial();
    let t = target();
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.connect(&t.addr).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let mut buf = [0u8; MAX_LEN];
    let n = Packet::Arm {
        seq: 1,
        rate_hz: 20_000.0,
        safe_v: 0.0,
        seed: 1,
    }
    .encode(&mut buf);
    sock.send(&buf[..n]).unwrap();
    // Answer 200 measurements with 5 V, then fall silent.
    let mut answered = 0;
    while answered < 200 {
        let n = sock.recv(&mut buf).unwrap();
        if let Some(Packet::Meas { seq, .. }) = Packet::decode(&buf[..n]) {
            let m = Packet::Cmd { seq, u_v: 5.0 }.encode(&mut buf);
            sock.send(&buf[..m]).unwrap();
            answered += 1;
        }
    }
    let silent = Instant::now();
    let last = loop {
        let n = sock.recv(&mut buf).unwrap();
        if let Some(p @ Packet::Meas { faults, .. }) = Packet::decode(&buf[..n]) {
            if faults != 0 {
                break Some(p);
            }
        }
    };
    assert!(silent.elapsed() < Duration::from_millis(300));
    match last {
        Some(Packet::Meas {
            faults,
            u_applied_v,
            ..
        }) => {
            assert_eq!(faults & FAULT_HOST_TIMEOUT, FAULT_HOST_TIMEOUT);
            assert_eq!(u_applied_v, 0.0);
        }
        other => panic!("{other:?}"),
    }
}

/// The first event is the run's start.
fn await_started(rx: &mut tokio::sync::broadcast::Receiver<ExperimentEvent>) {
    match rx.blocking_recv().unwrap() {
        ExperimentEvent::Started { .. } => {}
        other => panic!("{other:?}"),
    }
}

fn next_end(rx: &mut tokio::sync::broadcast::Receiver<ExperimentEvent>) -> Box<ExperimentResult> {
    loop {
        match rx.blocking_recv().unwrap() {
            ExperimentEvent::Finished { result, .. } | ExperimentEvent::Ended { result, .. } => {
                return result
            }
            ExperimentEvent::Started { .. } => {}
        }
    }
}

/// RELIABILITY 7 on hardware: the worker's tick panics mid-run. The watchdog's safe packet
/// reaches the real target process, which reports that it put its output at the safe value
/// because the host asked ("safe requested"); the experiment ends failed with the panic as
/// its reason; the instrument is in `fault`; after a reset the next experiment arms the
/// target again and runs to its end.
#[test]
fn a_panicking_tick_makes_the_target_safe_and_reset_recovers() {
    let _one = serial();
    let t = tolerant_target();
    let hw = tolerant_instrument(&t);
    let mut cfg = tolerant();
    cfg.inject.panic_at = Some((1, 2000));
    let exec = RtExecutor::start(hw.clone(), cfg).unwrap();
    let mut rx = exec.events();
    exec.submit("p".into(), prepare(STEP, &hw).unwrap())
        .unwrap();
    let r = next_end(&mut rx);
    assert_eq!(r.state, State::Failed);
    let e = r.error.clone().unwrap();
    assert!(
        e.contains("panicked") && e.contains("the watchdog forced the safe output"),
        "{e}"
    );
    let line = t.wait_line("sim-target: stopped", Duration::from_secs(5));
    assert!(line.contains("(safe requested)"), "{line}");
    assert_at_safe_value(&line);
    assert!(matches!(exec.status().state, InstrumentState::Fault(_)));
    exec.reset().unwrap();
    exec.submit("q".into(), prepare(STEP, &hw).unwrap())
        .unwrap();
    let r = next_end(&mut rx);
    assert_eq!(r.state, State::Done, "{:?}", r.error);
    let line = t.wait_line("sim-target: disarmed", Duration::from_secs(5));
    assert_at_safe_value(&line);
}

/// A target's "… output X V, safe value Y V" line: Y is the instrument's safe value and X
/// is it as the paper plant's DAC produces it (within half a code).
fn assert_at_safe_value(line: &str) {
    let num = |after: &str| -> f64 {
        let rest = &line[line.find(after).unwrap_or_else(|| panic!("{line}")) + after.len()..];
        rest.split(' ').next().unwrap().parse().unwrap()
    };
    let (held_v, safe_v) = (num("output "), num("safe value "));
    assert_eq!(
        safe_v,
        Instrument::new(PlantUri::Sim(PlantName::Paper))
            .limits
            .safe_v
    );
    let dac = piezo_control::presets::paper_plant().dac;
    let codes = (1u64 << dac.bits.expect("the paper plant has a DAC resolution")) - 1;
    let lsb_v = (dac.max_v - dac.min_v) / codes as f64;
    assert!((held_v - safe_v).abs() <= lsb_v / 2.0 + 1e-12, "{line}");
}

/// The issue's "a target silent for a few ms is a fault", with the default timeout: the
/// target process is stopped (SIGSTOP) as soon as the run has started; the run fails
/// with "silent for more than 5 ms" well within a second. (The stop comes within a few ms
/// of the first tick, so a loaded machine has next to no time to starve the target into a
/// spurious timeout first; if it did, the check before the stop says so.)
#[test]
fn a_silent_target_faults_the_run_within_the_default_timeout() {
    let _one = serial();
    let t = tolerant_target(); // its own host timeout is not what this test is about
    let hw = Instrument::new(PlantUri::parse(&format!("udp://{}", t.addr)).unwrap());
    assert_eq!(
        UdpTarget::parse(&t.addr).unwrap().timeout_ms,
        DEFAULT_TARGET_TIMEOUT_MS
    );
    let exec = RtExecutor::start(hw.clone(), tolerant()).unwrap();
    let mut rx = exec.events();
    let long = r#"{"kind":"step","loop":"closed","amplitude":20,"duration_s":30}"#;
    exec.submit("s".into(), prepare(long, &hw).unwrap())
        .unwrap();
    await_started(&mut rx);
    assert_eq!(
        exec.status().state,
        InstrumentState::Running,
        "the run faulted before the target was stopped"
    );
    assert!(
        rx.try_recv().is_err(),
        "the run ended before the target was stopped"
    );
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(t.child.id() as i32, libc::SIGSTOP) }, 0);
    let stopped = Instant::now();
    let r = next_end(&mut rx);
    let took = stopped.elapsed();
    // SAFETY: as above; let the target run again so that it can be killed and reaped.
    unsafe { libc::kill(t.child.id() as i32, libc::SIGCONT) };
    assert_eq!(r.state, State::Failed);
    let e = r.error.unwrap();
    assert!(
        e.contains(&format!(
            "silent for more than {DEFAULT_TARGET_TIMEOUT_MS} ms"
        )),
        "{e}"
    );
    assert!(took < Duration::from_secs(1), "{took:?}");
    assert!(matches!(exec.status().state, InstrumentState::Fault(_)));
}

#[test]
fn the_timeout_is_part_of_the_plant_uri_and_validated() {
    let uri = "udp://127.0.0.1:5555?timeout_ms=7";
    let p = PlantUri::parse(uri).unwrap();
    assert_eq!(p.to_string(), uri, "the health endpoint shows it as given");
    assert_eq!(p, PlantUri::Udp("127.0.0.1:5555?timeout_ms=7".into()));
    for bad in [
        "timeout_ms=0",
        "timeout_ms=1001",
        "timeout_ms=fast",
        "timeout=5",
    ] {
        let e = PlantUri::parse(&format!("udp://127.0.0.1:5555?{bad}")).unwrap_err();
        assert!(e.contains("timeout_ms"), "{bad}: {e}");
    }
}

/// RELIABILITY 6 on hardware, with the instrument's own overrun limit (more than 2000
/// missed deadlines in a 1 s window at 20 kHz): the target process is stopped for 150 ms
/// (3000 of its deadlines) just after the run started, within a long silence timeout; when
/// it resumes it skips those deadlines, as a real target's clock would, and reports them
/// missed. The run fails on the overrun limit.
#[test]
fn a_target_that_stalls_trips_the_overrun_limit() {
    let _one = serial();
    let t = tolerant_target();
    let hw =
        Instrument::new(PlantUri::parse(&format!("udp://{}?timeout_ms=1000", t.addr)).unwrap());
    let cfg = RtConfig::realtime();
    assert_eq!(cfg.safety, None, "the instrument's own limit");
    let exec = RtExecutor::start(hw.clone(), cfg).unwrap();
    let mut rx = exec.events();
    let long = r#"{"kind":"step","loop":"closed","amplitude":20,"duration_s":30}"#;
    exec.submit("o".into(), prepare(long, &hw).unwrap())
        .unwrap();
    await_started(&mut rx);
    assert_eq!(exec.status().state, InstrumentState::Running);
    assert!(
        rx.try_recv().is_err(),
        "the run ended before the target was stopped"
    );
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(t.child.id() as i32, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_millis(150));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(t.child.id() as i32, libc::SIGCONT) }, 0);
    let r = next_end(&mut rx);
    assert_eq!(r.state, State::Failed);
    let e = r.error.unwrap();
    let n: u64 = e
        .strip_prefix("overrun limit: ")
        .and_then(|n| n.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{e}"));
    assert!(n >= 2900, "150 ms are 3000 deadlines at 20 kHz: {e}");
    assert!(r.timing.unwrap().overruns >= n);
}
