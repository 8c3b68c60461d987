//! Persistence: kill -9 the server in the middle of an experiment, start it again on the
//! same data directory: finished results are there, the interrupted one is failed, never
//! running, and the database passes its integrity check (RELIABILITY.md 8, 19, 20).

mod common;
use common::*;
use serde_json::json;
use std::time::Duration;

#[tokio::test]
async fn kill_9_mid_experiment_then_restart_keeps_results_and_fails_the_interrupted() {
    let dir = temp_dir("restart");
    let mut finished = Vec::new();
    for round in 0..3 {
        let mut s = Server::start(&dir, &[]);
        let step = json!({"kind": "step", "loop": "closed", "amplitude": 20.0 + round as f64, "duration_s": 0.05});
        let (code, body) = submit(&s, &step).await;
        assert_eq!(code, 202, "{body}");
        let id = body["id"].as_str().unwrap().to_string();
        assert_eq!(
            wait_state(&s, &id, &["done"], Duration::from_secs(60)).await["state"],
            "done"
        );
        finished.push(id);
        let creep =
            json!({"kind": "creep", "loop": "closed", "amplitude": 10.0, "duration_s": 600.0});
        let (code, body) = submit(&s, &creep).await;
        assert_eq!(code, 202);
        let long = body["id"].as_str().unwrap().to_string();
        let (_, queued) = submit(&s, &creep).await;
        let queued = queued["id"].as_str().unwrap().to_string();
        wait_state(&s, &long, &["running"], Duration::from_secs(30)).await;
        s.kill(); // SIGKILL

        let s = Server::start(&dir, &[]);
        for f in &finished {
            let r = get_json(&s, &format!("/api/experiments/{f}")).await;
            assert_eq!(r["state"], "done", "{f} after restart {round}");
            let csv = auth(client().get(s.url(&format!("/api/experiments/{f}/data.csv"))))
                .send()
                .await
                .unwrap()
                .text()
                .await
                .unwrap();
            assert_eq!(
                csv.lines().count() as u64,
                r["samples"].as_u64().unwrap() + 1
            );
        }
        for i in [&long, &queued] {
            let r = get_json(&s, &format!("/api/experiments/{i}")).await;
            assert_eq!(r["state"], "failed", "{r}");
            assert_eq!(r["error"], "interrupted: the server stopped");
        }
        let h = get_json(&s, "/api/health").await;
        assert_eq!(h["state"], "idle");
        drop(s);
    }
    let db = rusqlite_free_integrity(&dir);
    assert!(db, "integrity_check");
}

/// Open the store the way the server does and run `PRAGMA integrity_check`.
fn rusqlite_free_integrity(dir: &std::path::Path) -> bool {
    let (store, _) = piezo_lab::store::Store::open(dir).unwrap();
    store.integrity_ok().unwrap()
}
