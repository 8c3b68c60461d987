//! Helpers of the web tests: start the real binary (`piezo-lab serve`) on a loopback port
//! with a temporary data directory, and talk to it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const TOKEN: &str = "test-token-0123456789";

/// A running server; killed (SIGKILL) when dropped.
pub struct Server {
    pub child: Child,
    pub addr: String,
    pub data_dir: PathBuf,
    pub url_line: String,
}

pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "piezo-web-{tag}-{}-{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

impl Server {
    /// `serve --bind 127.0.0.1:0 --data-dir DIR --token TOKEN` plus `extra`.
    pub fn start(data_dir: &Path, extra: &[&str]) -> Self {
        let mut args = vec!["serve", "--bind", "127.0.0.1:0", "--token", TOKEN];
        args.extend_from_slice(extra);
        Self::start_args(data_dir, &args, &[])
    }

    /// `piezo-lab ARGS --data-dir DIR` with environment `env`.
    pub fn start_args(data_dir: &Path, args: &[&str], env: &[(&str, &str)]) -> Self {
        Self::start_with(data_dir, args, env, |_| {})
    }

    /// As [`Server::start_args`], with `configure` applied to the command before it runs.
    pub fn start_with(
        data_dir: &Path,
        args: &[&str],
        env: &[(&str, &str)],
        configure: impl FnOnce(&mut Command),
    ) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_piezo-lab"));
        cmd.args(args)
            .arg("--data-dir")
            .arg(data_dir)
            .env_remove("PIEZO_LAB_TOKEN")
            .stdout(Stdio::piped())
            .stderr(Stdio::null());
        for (k, v) in env {
            cmd.env(k, v);
        }
        configure(&mut cmd);
        let mut child = cmd.spawn().expect("start piezo-lab serve");
        let out = child.stdout.take().unwrap();
        let mut lines = BufReader::new(out).lines();
        let mut addr = None;
        let mut url_line = String::new();
        for _ in 0..10 {
            let Some(Ok(line)) = lines.next() else { break };
            if let Some(a) = line.strip_prefix("piezo-lab: serving on http://") {
                addr = Some(a.trim().to_string());
            }
            if line.contains("?token=") {
                url_line = line;
                break;
            }
        }
        // Keep draining stdout so the server never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines.by_ref() {});
        let addr = addr.expect("the server printed its address");
        Self {
            child,
            addr,
            data_dir: data_dir.to_path_buf(),
            url_line,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    pub fn port(&self) -> u16 {
        self.addr.rsplit(':').next().unwrap().parse().unwrap()
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

pub fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap()
}

pub fn auth(rb: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
    rb.header("authorization", format!("Bearer {TOKEN}"))
}

/// POST a spec; the status and the JSON body.
pub async fn submit(s: &Server, spec: &serde_json::Value) -> (u16, serde_json::Value) {
    let r = auth(client().post(s.url("/api/experiments")))
        .json(spec)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(serde_json::Value::Null))
}

pub async fn get_json(s: &Server, path: &str) -> serde_json::Value {
    auth(client().get(s.url(path)))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Poll an experiment until its state is one of `states` (bounded).
pub async fn wait_state(
    s: &Server,
    id: &str,
    states: &[&str],
    limit: Duration,
) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let r = get_json(s, &format!("/api/experiments/{id}")).await;
        if states.iter().any(|st| r["state"] == *st) {
            return r;
        }
        assert!(
            t0.elapsed() < limit,
            "{id} stayed {} for {limit:?}",
            r["state"]
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
