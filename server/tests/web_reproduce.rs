//! The paper suite over REST against the built binary: POST /api/reproduce queues it, a
//! second one is refused while it runs, progress advances, and the finished report (table
//! and self-contained HTML) is served and survives a restart.

mod common;
use common::*;
use std::time::{Duration, Instant};

#[tokio::test]
async fn the_paper_suite_runs_over_rest() {
    let dir = temp_dir("reproduce");
    let mut s = Server::start(&dir, &[]);
    let r = auth(client().post(s.url("/api/reproduce")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    let id = r.json::<serde_json::Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let again = auth(client().post(s.url("/api/reproduce")))
        .send()
        .await
        .unwrap();
    assert_eq!(again.status().as_u16(), 409, "one report at a time");
    let bad = auth(client().get(s.url("/api/reports/not-an-id")))
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status().as_u16(), 404);

    let start = Instant::now();
    let mut last = -1.0;
    let report = loop {
        let r = get_json(&s, &format!("/api/reports/{id}")).await;
        let p = r["progress"].as_f64().unwrap();
        assert!(p >= last, "progress never goes back: {p} after {last}");
        last = p;
        if r["state"] != "running" {
            break r;
        }
        assert!(
            start.elapsed() < Duration::from_secs(600),
            "the suite did not finish: {r}"
        );
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert_eq!(report["state"], "done", "{report}");
    let rows = report["summary"]["rows"].as_array().unwrap();
    let bw = rows
        .iter()
        .find(|r| r["id"] == "fig6b_bandwidth_hz")
        .unwrap();
    // The paper states 113 Hz; W with tr = 15 ms predicts 31.8 Hz: flagged, not hidden.
    assert_eq!(bw["stated"], 113.0);
    assert_eq!(bw["predicted_agrees"], false);

    let html_path = format!("/api/reports/{id}/report.html");
    let html = auth(client().get(s.url(&html_path)))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        html.contains("<html") && html.contains("113"),
        "a report page"
    );

    s.kill();
    let s = Server::start(&dir, &[]);
    let back = get_json(&s, &format!("/api/reports/{id}")).await;
    assert_eq!(
        back["state"], "done",
        "finished reports survive a restart: {back}"
    );
}
