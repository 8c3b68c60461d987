//! Progress and time left of a realtime experiment over real sockets (issue 4, "a progress
//! bar with time left"): `GET /api/experiments/{id}` while it runs and the telemetry
//! `status` of the frames and status messages that name it.
//!
//! What is asserted (never wall-clock speed): the state goes queued → running → done, never
//! back; while running, `progress` stays in 0..1 and never decreases, `time_left_s` never
//! increases and equals the plant time still to run, `(1 − progress) · plant_time_s` (a
//! realtime run ticks once per period); once done, progress 1 and time left 0. Telemetry
//! progress rises from near 0 to near 1 without going back. The one use of the wall clock is
//! a bound the pacing guarantees whatever the load: time left cannot fall faster than wall
//! time passes (a realtime loop never runs ahead of its deadlines; missed ones are skipped).
//!
//! The server runs with `--overrun-limit` raised: on a shared 2-core VM under parallel builds
//! the worker misses more than 10 % of its deadlines and the overrun stop (RELIABILITY.md 6,
//! tested in rt_faults.rs) would end the run; this test is about progress, not deadlines.

mod common;
use common::*;
use futures_util::StreamExt;
use serde_json::{json, Value};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{client::IntoClientRequest, Message};

struct Poll {
    sent: Instant,
    received: Instant,
    doc: Value,
}

#[tokio::test]
async fn realtime_progress_rises_to_one_and_time_left_falls_to_zero() {
    let s = Server::start(&temp_dir("progress"), &["--overrun-limit", "1000000000"]);
    // Telemetry first, so that it sees the whole run.
    let url = format!("ws://{}/api/telemetry?token={TOKEN}", s.addr);
    let mut req = url.into_client_request().unwrap();
    req.headers_mut()
        .insert("sec-websocket-protocol", "piezo-lab.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(req).await.unwrap();
    let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
    let telemetry = tokio::spawn(async move {
        let mut statuses: Vec<Value> = Vec::new();
        loop {
            let m = tokio::select! {
                m = ws.next() => m,
                _ = &mut stopped => break,
            };
            let Some(Ok(m)) = m else { break };
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["status"].is_object() {
                    statuses.push(v["status"].clone());
                }
            }
        }
        statuses
    });

    let spec = json!({"kind": "sine", "loop": "closed", "amplitude": 5.0, "offset": 10.0,
        "frequency_hz": 2.0, "cycles": 3, "pace": "realtime"});
    // A realtime run on an overloaded VM can still be stopped by the worker watchdog (a
    // stall > 50 ms, RELIABILITY.md 7): that is a safety stop, not a progress fault. Such a
    // run is checked like the others up to where it stopped, the fault is reset, and the
    // experiment is run again (5 attempts, then the test fails saying so); any other
    // ending fails the test at once.
    const ATTEMPTS: usize = 5;
    let mut attempt = 0;
    let (id, plant_time_s, polls) = loop {
        attempt += 1;
        let (id, plant_time_s, polls) = run_and_poll(&s, &spec).await;
        let last = &polls.last().unwrap().doc;
        let err = last["error"].as_str().unwrap_or_default();
        if last["state"] == "failed" && err.starts_with("watchdog") {
            eprintln!("attempt {attempt} stopped by a safety check: {err}");
            check_running(&polls, plant_time_s);
            assert!(
                attempt < ATTEMPTS,
                "{ATTEMPTS} realtime runs in a row stopped by the watchdog: the machine is \
                 too loaded to run the loop in real time ({err})"
            );
            tokio::time::sleep(Duration::from_secs(1)).await;
            let r = auth(client().post(s.url("/api/reset")))
                .send()
                .await
                .unwrap();
            assert!(r.status().is_success());
            continue;
        }
        break (id, plant_time_s, polls);
    };
    // States: queued*, running+, then done — never back.
    let running = check_running(&polls, plant_time_s);
    let order = |st: &str| ["queued", "running", "done"].iter().position(|x| *x == st);
    let states: Vec<&str> = polls
        .iter()
        .map(|p| p.doc["state"].as_str().unwrap())
        .collect();
    let last = polls.last().unwrap();
    assert_eq!(last.doc["state"], "done", "{}", last.doc);
    assert!(
        states.windows(2).all(|w| order(w[0]) <= order(w[1])),
        "states went back: {states:?}"
    );
    assert_eq!(last.doc["progress"], 1.0);
    assert_eq!(last.doc["time_left_s"], 0.0);

    assert!(
        running.len() >= 5,
        "only {} polls saw it running",
        running.len()
    );
    let inside = running
        .iter()
        .filter(|p| (0.05..0.95).contains(&p.doc["progress"].as_f64().unwrap()))
        .count();
    assert!(inside >= 3, "{inside} polls between 5 % and 95 %");

    // Telemetry: the progress of the frames and status messages naming the experiment
    // (its last frames left the hub before the result was stored; a status message
    // follows within 250 ms).
    tokio::time::sleep(Duration::from_millis(600)).await;
    stop.send(()).unwrap();
    let statuses = telemetry.await.unwrap();
    let prog: Vec<f64> = statuses
        .iter()
        .filter(|st| st["experiment"] == id.as_str())
        .map(|st| st["progress"].as_f64().unwrap())
        .collect();
    assert!(prog.len() >= 10, "{} telemetry statuses", prog.len());
    assert!(
        prog.windows(2).all(|w| w[1] >= w[0]),
        "telemetry progress went back: {prog:?}"
    );
    assert!(prog[0] < 0.1, "first telemetry progress {}", prog[0]);
    assert!(
        *prog.last().unwrap() > 0.9,
        "last telemetry progress {}",
        prog.last().unwrap()
    );
    assert!(prog.iter().all(|p| (0.0..=1.0).contains(p)));
    let rt = last.doc["wall_time_s"].as_f64().unwrap();
    eprintln!(
        "progress: {} polls running, {} telemetry statuses; {plant_time_s} s of plant time in {rt:.2} s",
        running.len(),
        prog.len()
    );
}

/// Submit `spec` and poll its result every 20 ms until it has ended.
async fn run_and_poll(s: &Server, spec: &Value) -> (String, f64, Vec<Poll>) {
    let (code, body) = submit(s, spec).await;
    assert_eq!(code, 202, "{body}");
    let id = body["id"].as_str().unwrap().to_string();
    let plant_time_s = body["plant_time_s"].as_f64().unwrap();
    assert_eq!(plant_time_s, 1.5);
    let path = format!("/api/experiments/{id}");
    let mut polls = Vec::new();
    let t0 = Instant::now();
    loop {
        let sent = Instant::now();
        let doc = get_json(s, &path).await;
        let received = Instant::now();
        let state = doc["state"].as_str().unwrap().to_string();
        polls.push(Poll {
            sent,
            received,
            doc,
        });
        if state != "queued" && state != "running" {
            return (id, plant_time_s, polls);
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "still {state}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The polls that saw the experiment running: progress in 0..1 and never back, time left
/// the plant time still to run, never up, and not falling faster than wall time.
fn check_running(polls: &[Poll], plant_time_s: f64) -> Vec<&Poll> {
    let running: Vec<&Poll> = polls
        .iter()
        .filter(|p| p.doc["state"] == "running")
        .collect();
    let fs = 20_000.0;
    for p in &running {
        let prog = p.doc["progress"].as_f64().unwrap();
        let left = p.doc["time_left_s"]
            .as_f64()
            .expect("time_left_s while running");
        assert!((0.0..=1.0).contains(&prog), "progress {prog}");
        assert!(
            (left - (1.0 - prog) * plant_time_s).abs() < 1e-9,
            "time left {left} s at progress {prog} of {plant_time_s} s"
        );
    }
    for w in running.windows(2) {
        let (a, b) = (&w[0].doc, &w[1].doc);
        let (pa, pb) = (
            a["progress"].as_f64().unwrap(),
            b["progress"].as_f64().unwrap(),
        );
        assert!(pb >= pa, "progress went back: {pa} → {pb}");
        let (la, lb) = (
            a["time_left_s"].as_f64().unwrap(),
            b["time_left_s"].as_f64().unwrap(),
        );
        assert!(lb <= la, "time left rose: {la} → {lb}");
        // Not faster than the wall clock: between the two status reads at most the wall
        // time from sending the first request to receiving the second answer passed.
        let wall = w[1].received.duration_since(w[0].sent).as_secs_f64();
        assert!(
            la - lb <= wall + 1.0 / fs + 1e-9,
            "time left fell {} s in {wall} s of wall time",
            la - lb
        );
    }
    running
}
