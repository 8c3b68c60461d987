//! The paper suite over REST: `POST /api/reproduce` runs `report::reproduce` on a background
//! thread into `DATA_DIR/reports/{id}`; `GET /api/reports/{id}` gives its state and progress
//! (and the summary when done); `GET /api/reports/{id}/report.html` the report itself.
//! Finished reports are read back from disk after a restart.

use super::app::AppState;
use super::error::AppError;
use super::openapi::ErrorBody;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// A report being made or made.
#[derive(Debug, Clone)]
struct Job {
    state: &'static str,
    progress: f64,
    stage: String,
    error: Option<String>,
    summary: Option<Value>,
}

fn jobs() -> &'static Mutex<HashMap<String, Job>> {
    static JOBS: OnceLock<Mutex<HashMap<String, Job>>> = OnceLock::new();
    JOBS.get_or_init(Mutex::default)
}

fn set(id: &str, f: impl FnOnce(&mut Job)) {
    if let Some(j) = jobs().lock().unwrap_or_else(|e| e.into_inner()).get_mut(id) {
        f(j);
    }
}

fn running() -> bool {
    jobs()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .values()
        .any(|j| j.state == "running")
}

/// Ids are UUIDs: anything else is refused before it touches a path.
fn checked(id: &str) -> Result<&str, AppError> {
    uuid::Uuid::parse_str(id)
        .map(|_| id)
        .map_err(|_| AppError::NotFound(format!("no report {id:?}")))
}

/// Queue the paper suite: identification, every experiment of the paper, comparison and
/// robustness, written as a report.
#[utoipa::path(post, path = "/api/reproduce", tag = "reports",
    responses((status = 202, description = "the report id", body = Value),
              (status = 409, description = "a report is already being made", body = ErrorBody)))]
pub async fn reproduce(State(st): State<AppState>) -> Result<(StatusCode, Json<Value>), AppError> {
    if running() {
        return Err(AppError::Conflict(
            "a report is already being made: wait for it to finish".into(),
        ));
    }
    let id = uuid::Uuid::new_v4().to_string();
    let job = Job {
        state: "running",
        progress: 0.0,
        stage: "queued".into(),
        error: None,
        summary: None,
    };
    jobs()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert(id.clone(), job);
    let out = st.store.reports_dir().join(&id);
    let inst = Arc::clone(&st.inst);
    let job_id = id.clone();
    std::thread::Builder::new()
        .name("reproduce".into())
        .spawn(move || {
            let progress = |p: f64, what: &str| {
                set(&job_id, |j| (j.progress, j.stage) = (p, what.to_string()))
            };
            match crate::report::reproduce(&inst, &out, &progress) {
                Ok(r) => set(&job_id, |j| {
                    j.state = "done";
                    j.progress = 1.0;
                    j.summary = Some(crate::report::summary_json(&r));
                }),
                Err(e) => {
                    tracing::warn!(error = %e, "reproduce failed");
                    set(&job_id, |j| {
                        (j.state, j.error) = ("failed", Some(format!("{e:#}")))
                    });
                }
            }
        })
        .map_err(|e| AppError::internal("starting the report thread", e))?;
    Ok((StatusCode::ACCEPTED, Json(json!({ "id": id }))))
}

/// A report's state and progress; its summary (the table, comparison, robustness) when done.
#[utoipa::path(get, path = "/api/reports/{id}", tag = "reports",
    params(("id" = String, Path, description = "report id")),
    responses((status = 200, description = "the report", body = Value),
              (status = 404, description = "no such report", body = ErrorBody)))]
pub async fn report(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, AppError> {
    let id = checked(&id)?;
    let job = jobs()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(id)
        .cloned();
    if let Some(j) = job {
        return Ok(Json(json!({
            "id": id, "state": j.state, "progress": j.progress, "stage": j.stage,
            "error": j.error, "summary": j.summary,
        })));
    }
    let path = st.store.reports_dir().join(id).join("report.json");
    let text = tokio::fs::read_to_string(&path)
        .await
        .map_err(|_| AppError::NotFound(format!("no report {id:?}")))?;
    let summary: Value =
        serde_json::from_str(&text).map_err(|e| AppError::internal("reading the report", e))?;
    Ok(Json(
        json!({ "id": id, "state": "done", "progress": 1.0, "stage": "done", "error": null, "summary": summary }),
    ))
}

/// The report as a self-contained HTML page.
#[utoipa::path(get, path = "/api/reports/{id}/report.html", tag = "reports",
    params(("id" = String, Path, description = "report id")),
    responses((status = 200, description = "the report", content_type = "text/html"),
              (status = 404, description = "no such report (or not finished)", body = ErrorBody)))]
pub async fn report_html(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, AppError> {
    let id = checked(&id)?;
    let path = st.store.reports_dir().join(id).join("report.html");
    let html = tokio::fs::read(&path).await.map_err(|_| {
        AppError::NotFound(format!("report {id:?} is not finished or does not exist"))
    })?;
    Ok(([(header::CONTENT_TYPE, "text/html; charset=utf-8")], html).into_response())
}
