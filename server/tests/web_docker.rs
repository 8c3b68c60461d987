//! The exact command the container runs (docker/Dockerfile's CMD), started natively:
//! `piezo-lab serve --bind 0.0.0.0:PORT --data-dir DIR` with the token from the environment.
//! Without the token it refuses to bind a non-loopback address.

mod common;
use common::*;
use std::process::Command;

#[test]
fn dockerfile_command_is_the_one_tested() {
    let df = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docker/Dockerfile"))
        .unwrap();
    assert!(
        df.contains(
            r#"CMD ["piezo-lab", "serve", "--bind", "0.0.0.0:8080", "--data-dir", "/data"]"#
        ),
        "the Dockerfile's CMD changed: change this test with it"
    );
    assert!(df.contains("USER "), "non-root user");
}

#[tokio::test]
async fn the_container_command_serves_with_the_token_from_the_environment() {
    let dir = temp_dir("docker");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let bind = format!("0.0.0.0:{port}");
    let s = Server::start_args(
        &dir,
        &["serve", "--bind", &bind],
        &[("PIEZO_LAB_TOKEN", TOKEN)],
    );
    let c = client();
    let url = format!("http://127.0.0.1:{port}");
    let h = c.get(format!("{url}/api/health")).send().await.unwrap();
    assert_eq!(h.status(), 200);
    let r = c
        .get(format!("{url}/api/experiments"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let r = auth(c.get(format!("{url}/api/experiments")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(
        s.url_line
            .contains(&format!("127.0.0.1:{port}/?token={TOKEN}")),
        "{}",
        s.url_line
    );
}

#[test]
fn a_non_loopback_bind_without_a_token_is_refused() {
    let out = Command::new(env!("CARGO_BIN_EXE_piezo-lab"))
        .args(["serve", "--bind", "0.0.0.0:0", "--data-dir"])
        .arg(temp_dir("notoken"))
        .env_remove("PIEZO_LAB_TOKEN")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--bind") && err.contains("token"), "{err}");
}
