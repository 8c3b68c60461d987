//! The `piezo-lab run` command line as a user meets it: exit codes, messages naming the
//! field, the result document, and the files `--out` writes.

use std::io::Write;
use std::process::{Command, Stdio};

fn run(spec: &str, args: &[&str]) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_piezo-lab"))
        .arg("run")
        .arg("-")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn piezo-lab");
    // The process may refuse its arguments before reading standard input.
    let _ = child.stdin.take().unwrap().write_all(spec.as_bytes());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn invalid_specs_exit_2_naming_the_field() {
    let cases = [
        (
            r#"{"kind":"step","loop":"closed","amplitude":"x"}"#,
            "amplitude",
        ),
        (r#"{"kind":"twirl","loop":"closed"}"#, "kind"),
        (
            r#"{"kind":"step","loop":"closed","amplitude":1,"colour":"red"}"#,
            "colour",
        ),
        (
            r#"{"kind":"step","loop":"open","amplitude":1e6}"#,
            "amplitude",
        ),
        (
            r#"{"kind":"sine","loop":"open","amplitude":1,"frequency_hz":5000}"#,
            "frequency_hz",
        ),
        (
            r#"{"kind":"bode","loop":"open","amplitude":1,"points":401}"#,
            "points",
        ),
        (
            r#"{"kind":"step","loop":"open","amplitude":1,"duration_s":-1}"#,
            "duration_s",
        ),
        (
            r#"{"kind":"step","loop":"open","amplitude":1,"duration_s":4000}"#,
            "duration_s",
        ),
        (
            r#"{"kind":"sine","loop":"open","amplitude":1,"frequency_hz":0.001,"cycles":10}"#,
            "cycles",
        ),
        (
            r#"{"kind":"step","loop":"open","amplitude":1,"controller":"pid"}"#,
            "controller",
        ),
        (r#"{"loop":"open","amplitude":1}"#, "kind"),
        (
            r#"{"kind":"step","loop":"closed","amplitude":50}"#,
            "amplitude",
        ),
        ("not json", "spec"),
    ];
    for (spec, field) in cases {
        let (code, out, err) = run(spec, &[]);
        assert_eq!(code, 2, "{spec}: {err}");
        assert!(out.is_empty(), "{spec}: nothing on stdout");
        assert!(
            err.contains(field),
            "{spec}: message {err:?} should name {field}"
        );
    }
}

#[test]
fn a_bad_plant_is_a_failure_not_a_spec_error() {
    let (code, _, err) = run(
        r#"{"kind":"step","loop":"open","amplitude":1}"#,
        &["--plant", "sim:moon"],
    );
    assert_eq!(code, 1);
    assert!(err.contains("--plant"));
}

#[test]
fn a_step_prints_one_result_and_writes_its_files() {
    let dir = std::env::temp_dir().join(format!("piezo-lab-cli-{}", std::process::id()));
    let spec = r#"{"kind":"step","loop":"closed","amplitude":23.0,"duration_s":0.05}"#;
    let (code, out, err) = run(spec, &["--out", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value = serde_json::from_str(&out).expect("stdout is one JSON document");
    for k in [
        "id",
        "spec",
        "state",
        "progress",
        "error",
        "metrics",
        "samples",
        "plant_time_s",
        "wall_time_s",
        "models",
    ] {
        assert!(r.get(k).is_some(), "missing {k}");
    }
    assert_eq!(r["state"], "done");
    // 5 ms pre-roll + 50 ms at 20 kHz.
    assert_eq!(r["samples"], 1100);
    let csv = std::fs::read_to_string(dir.join("data.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("t_s,yr_um,y_um,u_v"));
    assert_eq!(lines.count(), 1100);
    let svg = std::fs::read_to_string(dir.join("figure.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("µm"));
    let png = std::fs::read(dir.join("figure.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_same_spec_and_seed_give_the_same_metrics() {
    let spec = r#"{"kind":"step","loop":"closed","amplitude":10.0,"duration_s":0.03,"seed":7}"#;
    let a: serde_json::Value = serde_json::from_str(&run(spec, &[]).1).unwrap();
    let b: serde_json::Value = serde_json::from_str(&run(spec, &[]).1).unwrap();
    assert_eq!(a["metrics"], b["metrics"]);
    let other = spec.replace("\"seed\":7", "\"seed\":8");
    let c: serde_json::Value = serde_json::from_str(&run(&other, &[]).1).unwrap();
    assert_ne!(a["metrics"], c["metrics"]);
}
