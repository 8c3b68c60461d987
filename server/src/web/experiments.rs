//! `/api/experiments`: submit (validated, queued), list, get, recording as CSV, figure
//! (SVG/PNG rendered from the stored recording), cancel.

use super::app::AppState;
use super::error::AppError;
use super::openapi::{ErrorBody, Queued, ResultDoc};
use crate::exec::SubmitError;
use crate::experiment::{execute::prepare, figures, ExperimentResult, Program, State};
use axum::body::{Body, Bytes};
use axum::extract::{Path, State as AxState};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::{json, Value};
use utoipa_axum::{router::OpenApiRouter, routes};

/// The routes of this resource.
pub fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create, list))
        .routes(routes!(get_one))
        .routes(routes!(data_csv))
        .routes(routes!(figure_svg))
        .routes(routes!(figure_png))
        .routes(routes!(cancel))
}

fn require_json(headers: &HeaderMap) -> Result<(), AppError> {
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let mime = ct.split(';').next().unwrap_or("").trim();
    if mime.eq_ignore_ascii_case("application/json") {
        Ok(())
    } else {
        Err(AppError::UnsupportedMedia)
    }
}

/// Submit an experiment spec (API.md "Experiment spec").
#[utoipa::path(post, path = "/api/experiments", tag = "experiments",
    request_body(content = Object, content_type = "application/json", description = "the spec"),
    responses(
        (status = 202, description = "queued", body = Queued),
        (status = 400, description = "invalid spec; `field` names the offending field", body = ErrorBody),
        (status = 409, description = "the instrument is in fault", body = ErrorBody),
        (status = 413, description = "body too large", body = ErrorBody),
        (status = 415, description = "body is not JSON", body = ErrorBody),
        (status = 429, description = "the queue is full", body = ErrorBody),
        (status = 507, description = "the data directory cannot be written (disk full); nothing was queued", body = ErrorBody)))]
async fn create(
    AxState(st): AxState<AppState>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<(StatusCode, Json<Queued>), AppError> {
    require_json(&headers)?;
    let text = String::from_utf8(body.to_vec())
        .map_err(|_| AppError::bad("body", "is not valid UTF-8"))?;
    let inst = st.inst.clone();
    let program = tokio::task::spawn_blocking(move || prepare(&text, &inst))
        .await
        .map_err(|e| AppError::internal("validating the spec", e))?
        .map_err(|e| {
            // A syntax error has no field path: the document as a whole is at fault.
            let field = if e.field == "?" {
                "spec".into()
            } else {
                e.field
            };
            AppError::bad(field, e.message)
        })?;
    let id = uuid::Uuid::new_v4().to_string();
    let plant_time_s = program.plant_time_s();
    let mut queued = ExperimentResult::ended(id.clone(), program.spec.clone(), State::Queued, None);
    queued.plant_time_s = plant_time_s;
    let doc = serde_json::to_value(&queued).map_err(|e| AppError::internal("result", e))?;
    let (i, d) = (id.clone(), doc);
    st.db(move |s| s.insert(&i, &d)).await?;
    if let Err(e) = st.exec.submit(id.clone(), program) {
        let i = id.clone();
        st.db(move |s| s.remove(&i)).await?;
        return Err(match e {
            SubmitError::QueueFull(_) => AppError::QueueFull(e.to_string()),
            SubmitError::Fault(_) => AppError::Conflict(e.to_string()),
        });
    }
    tracing::info!(%id, "experiment queued");
    let q = Queued {
        id,
        state: "queued".into(),
        plant_time_s,
    };
    Ok((StatusCode::ACCEPTED, Json(q)))
}

/// What the overlay of the running state needs, read once per request.
struct Now {
    lives: super::progress::Lives,
    hardware: bool,
}

fn now(st: &AppState) -> Now {
    let (_, lives) = st.progress.status(&*st.exec);
    Now {
        lives,
        hardware: st.inst.is_hardware(),
    }
}

/// Overlay the live state, progress and time left (`time_left_s`, an extension of API.md:
/// wall time still needed, s) on a stored result. An experiment is `running` from the
/// worker's start of it until its result is stored; its progress never goes back; time left
/// is null while queued (the wait is unknown), an estimate while running (the plant time
/// still to run in realtime pace; extrapolated from the elapsed time in fast pace) and 0
/// once ended.
fn live(now: &Now, mut doc: Value) -> Value {
    let id = doc["id"].as_str().unwrap_or_default();
    let stored = doc["state"].as_str().unwrap_or_default();
    let unfinished = stored == "queued" || stored == "running";
    let time_left = match (unfinished, now.lives.get(id)) {
        (true, Some(l)) => {
            let realtime = now.hardware || doc["spec"]["pace"] == "realtime";
            let plant_time_s = doc["plant_time_s"].as_f64().unwrap_or(0.0);
            doc["state"] = json!("running");
            doc["progress"] = json!(l.progress);
            l.time_left_s(plant_time_s, realtime)
        }
        (true, None) => None,
        (false, _) => Some(0.0),
    };
    doc["time_left_s"] = json!(time_left);
    doc
}

/// Every result, newest first, without bulk data (models, frequency response).
#[utoipa::path(get, path = "/api/experiments", tag = "experiments",
    responses((status = 200, description = "results, newest first", body = Vec<ResultDoc>)))]
async fn list(AxState(st): AxState<AppState>) -> Result<Json<Vec<Value>>, AppError> {
    let all = st.db(|s| s.list()).await?;
    let now = now(&st);
    let out = all
        .into_iter()
        .map(|mut d| {
            if let Some(o) = d.as_object_mut() {
                o.remove("models");
                o.remove("frequency_response");
            }
            live(&now, d)
        })
        .collect();
    Ok(Json(out))
}

async fn find(st: &AppState, id: &str) -> Result<Value, AppError> {
    let i = id.to_string();
    st.db(move |s| s.get(&i))
        .await?
        .ok_or_else(|| AppError::NotFound(format!("id: no experiment {id:?}")))
}

/// One result.
#[utoipa::path(get, path = "/api/experiments/{id}", tag = "experiments",
    params(("id" = String, Path, description = "experiment id")),
    responses((status = 200, description = "the result", body = ResultDoc),
              (status = 404, description = "unknown id", body = ErrorBody)))]
async fn get_one(
    AxState(st): AxState<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, AppError> {
    let doc = find(&st, &id).await?;
    Ok(Json(live(&now(&st), doc)))
}

async fn recording_file(st: &AppState, id: &str) -> Result<std::path::PathBuf, AppError> {
    let doc = find(st, id).await?;
    let i = id.to_string();
    st.db(move |s| s.recording_of(&i)).await?.ok_or_else(|| {
        AppError::NotFound(format!(
            "id: experiment {id} has no recording (state {})",
            doc["state"].as_str().unwrap_or("?")
        ))
    })
}

/// Sends what a blocking writer writes as body chunks.
struct ChunkWriter(tokio::sync::mpsc::Sender<Result<Bytes, std::io::Error>>);

impl std::io::Write for ChunkWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0
            .blocking_send(Ok(Bytes::copy_from_slice(buf)))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "client gone"))?;
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The full-rate recording: `t_s,yr_um,y_um,u_v`.
#[utoipa::path(get, path = "/api/experiments/{id}/data.csv", tag = "experiments",
    params(("id" = String, Path, description = "experiment id")),
    responses((status = 200, description = "CSV, one row per tick", content_type = "text/csv", body = String),
              (status = 404, description = "unknown id or no recording", body = ErrorBody)))]
async fn data_csv(
    AxState(st): AxState<AppState>,
    Path(id): Path<String>,
) -> Result<Response, AppError> {
    let path = recording_file(&st, &id).await?;
    let rec = tokio::task::spawn_blocking(move || crate::store::files::read_recording(&path))
        .await
        .map_err(|e| AppError::internal("reading the recording", e))?
        .map_err(|e| AppError::internal("reading the recording", e))?;
    let (tx, mut rx) = tokio::sync::mpsc::channel(16);
    tokio::task::spawn_blocking(move || {
        if let Err(e) = rec.write_csv(ChunkWriter(tx)) {
            tracing::debug!(error = %e, "CSV download ended early");
        }
    });
    let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{id}.csv\""),
            ),
        ],
        Body::from_stream(stream),
    )
        .into_response())
}

async fn figure_of(st: &AppState, id: &str) -> Result<crate::figure::Figure, AppError> {
    let doc = find(st, id).await?;
    let path = recording_file(st, id).await?;
    let inst = st.inst.clone();
    tokio::task::spawn_blocking(move || {
        let rec = crate::store::files::read_recording(&path)
            .map_err(|e| AppError::internal("reading the recording", e))?;
        let program: Program = prepare(&doc["spec"].to_string(), &inst)
            .map_err(|e| AppError::internal("rebuilding the program", e))?;
        let result = result_from_doc(&program, &doc);
        Ok(figures::figure(&program, &result, &rec))
    })
    .await
    .map_err(|e| AppError::internal("rendering the figure", e))?
}

/// The parts of a stored result the figure reads (metrics, frequency response, id).
fn result_from_doc(program: &Program, doc: &Value) -> ExperimentResult {
    let mut r = ExperimentResult::ended(
        doc["id"].as_str().unwrap_or_default().to_string(),
        program.spec.clone(),
        State::Done,
        None,
    );
    if let Some(m) = doc["metrics"].as_object() {
        r.metrics = m.clone();
    }
    r.frequency_response = doc["frequency_response"].as_array().map(|pts| {
        pts.iter()
            .map(|p| piezo_control::metrics::BodePoint {
                frequency_hz: p["frequency_hz"].as_f64().unwrap_or(f64::NAN),
                gain_db: p["gain_db"].as_f64().unwrap_or(f64::NAN),
                phase_deg: p["phase_deg"].as_f64().unwrap_or(f64::NAN),
            })
            .collect()
    });
    r.samples = doc["samples"].as_u64().unwrap_or(0);
    r.plant_time_s = doc["plant_time_s"].as_f64().unwrap_or(0.0);
    r
}

fn figure_size(fig: &crate::figure::Figure) -> (u32, u32) {
    let h = figures::PANEL_HEIGHT_PX * fig.panels.len() as u32 + 80;
    (figures::WIDTH_PX, h)
}

/// The figure as SVG.
#[utoipa::path(get, path = "/api/experiments/{id}/figure.svg", tag = "experiments",
    params(("id" = String, Path, description = "experiment id")),
    responses((status = 200, description = "SVG", content_type = "image/svg+xml", body = String),
              (status = 404, description = "unknown id or no recording", body = ErrorBody)))]
async fn figure_svg(
    AxState(st): AxState<AppState>,
    Path(id): Path<String>,
) -> Result<Response, AppError> {
    let fig = figure_of(&st, &id).await?;
    let (w, h) = figure_size(&fig);
    let svg = tokio::task::spawn_blocking(move || crate::figure::render_svg(&fig, w, h))
        .await
        .map_err(|e| AppError::internal("rendering the figure", e))?
        .map_err(|e| AppError::internal("rendering the figure", e))?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

/// The figure as PNG.
#[utoipa::path(get, path = "/api/experiments/{id}/figure.png", tag = "experiments",
    params(("id" = String, Path, description = "experiment id")),
    responses((status = 200, description = "PNG", content_type = "image/png", body = Vec<u8>),
              (status = 404, description = "unknown id or no recording", body = ErrorBody)))]
async fn figure_png(
    AxState(st): AxState<AppState>,
    Path(id): Path<String>,
) -> Result<Response, AppError> {
    let fig = figure_of(&st, &id).await?;
    let (w, h) = figure_size(&fig);
    let png = tokio::task::spawn_blocking(move || crate::figure::render_png(&fig, w, h))
        .await
        .map_err(|e| AppError::internal("rendering the figure", e))?
        .map_err(|e| AppError::internal("rendering the figure", e))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// Cancel a queued or running experiment (the output ramps to the safe value).
#[utoipa::path(post, path = "/api/experiments/{id}/cancel", tag = "experiments",
    params(("id" = String, Path, description = "experiment id")),
    responses((status = 202, description = "cancelling", body = Queued),
              (status = 404, description = "unknown id", body = ErrorBody),
              (status = 409, description = "already finished", body = ErrorBody)))]
async fn cancel(
    AxState(st): AxState<AppState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<Queued>), AppError> {
    let doc = find(&st, &id).await?;
    if !st.exec.cancel(&id) {
        return Err(AppError::Conflict(format!(
            "id: experiment {id} is already {}",
            doc["state"].as_str().unwrap_or("finished")
        )));
    }
    let i = id.clone();
    let was_queued = st
        .db(move |s| s.transition(&i, &["queued"], "cancelled", Some("cancelled by the user")))
        .await?;
    let state = if was_queued {
        "cancelled"
    } else {
        "cancelling"
    };
    let q = Queued {
        id,
        state: state.into(),
        plant_time_s: doc["plant_time_s"].as_f64().unwrap_or(0.0),
    };
    Ok((StatusCode::ACCEPTED, Json(q)))
}
