//! The panel (`web/`) and vendored files (`static/`), embedded in the binary, served with an
//! ETag and Cache-Control; `/?token=T` sets the token cookie the way Jupyter does.

use super::app::AppState;
use super::auth::{query_param, COOKIE};
use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use rust_embed::RustEmbed;

#[derive(RustEmbed)]
#[folder = "../web/"]
struct Panel;

#[derive(RustEmbed)]
#[folder = "../static/"]
struct Static;

/// `/` and every file of the panel.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/", get(index))
        .route("/{*path}", get(file))
}

async fn index(State(st): State<AppState>, req: Request) -> Response {
    if let Some(token) = query_param(req.uri().query().unwrap_or(""), "token") {
        if !st.auth.is_token(&token) {
            return (
                StatusCode::UNAUTHORIZED,
                Html(
                    "<!doctype html><title>piezo-lab</title><p>Wrong token: open the URL \
                      that <code>piezo-lab serve</code> printed.</p>",
                ),
            )
                .into_response();
        }
        let cookie = format!("{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/");
        return (
            StatusCode::SEE_OTHER,
            [(header::SET_COOKIE, cookie), (header::LOCATION, "/".into())],
        )
            .into_response();
    }
    serve::<Panel>("index.html", req.headers(), "no-cache")
}

async fn file(req: Request) -> Response {
    let path = req.uri().path().trim_start_matches('/').to_string();
    match path.strip_prefix("static/") {
        Some(rest) => serve::<Static>(rest, req.headers(), "public, max-age=3600"),
        None => serve::<Panel>(&path, req.headers(), "no-cache"),
    }
}

fn serve<E: RustEmbed>(path: &str, headers: &HeaderMap, cache: &'static str) -> Response {
    let Some(f) = E::get(path) else {
        return (StatusCode::NOT_FOUND, "not found").into_response();
    };
    let hash = f.metadata.sha256_hash();
    let etag = format!(
        "\"{}\"",
        hash[..12]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    );
    let fresh = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|t| t.trim() == etag));
    let common = [
        (header::ETAG, etag.clone()),
        (header::CACHE_CONTROL, cache.to_string()),
    ];
    if fresh {
        return (StatusCode::NOT_MODIFIED, common).into_response();
    }
    let mime = mime_guess::from_path(path).first_or_octet_stream();
    (
        common,
        [(header::CONTENT_TYPE, mime.essence_str().to_string())],
        f.data.into_owned(),
    )
        .into_response()
}
