//! The application: shared state (a small `Clone` of handles) and `fn app(state) -> Router`
//! with every route, the guard (Host, Origin, token) and the body limit.

use super::{assets, auth, control, experiments, openapi::ApiDoc, telemetry};
use crate::exec::Executor;
use crate::instrument::Instrument;
use crate::store::{Store, StoreError};
use axum::extract::DefaultBodyLimit;
use axum::http::{header, HeaderValue};
use axum::routing::get;
use axum::{Json, Router};
use std::sync::Arc;
use tower_http::set_header::SetResponseHeaderLayer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

/// Largest request body accepted (bytes): specs are a few hundred.
pub const BODY_LIMIT: usize = 64 * 1024;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// Runs the experiments (the realtime worker).
    pub exec: Arc<dyn Executor>,
    /// Results and recordings.
    pub store: Arc<Store>,
    /// The instrument's settings.
    pub inst: Arc<Instrument>,
    /// Token and names.
    pub auth: Arc<auth::Auth>,
    /// The telemetry hub.
    pub hub: telemetry::Hub,
    /// Progress and time left of the running experiment.
    pub progress: Arc<super::progress::Tracker>,
}

impl AppState {
    /// Run a store operation off the async threads.
    pub async fn db<T: Send + 'static>(
        &self,
        f: impl FnOnce(&Store) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, super::error::AppError> {
        let store = self.store.clone();
        tokio::task::spawn_blocking(move || f(&store))
            .await
            .map_err(|e| super::error::AppError::internal("storage", e))?
            .map_err(Into::into)
    }
}

/// The `/api` routes with their OpenAPI description.
pub fn api() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(experiments::routes())
        .merge(control::routes())
        .merge(telemetry::routes())
        .split_for_parts()
}

/// The whole application.
pub fn app(state: AppState) -> Router {
    let (api, doc) = api();
    let doc = Arc::new(doc);
    api.route(
        "/api/openapi.json",
        get(move || {
            let doc = doc.clone();
            async move { Json((*doc).clone()) }
        }),
    )
    .merge(assets::routes())
    .layer(DefaultBodyLimit::max(BODY_LIMIT))
    .layer(axum::middleware::from_fn_with_state(
        state.clone(),
        auth::guard,
    ))
    .layer(SetResponseHeaderLayer::if_not_present(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    ))
    .layer(SetResponseHeaderLayer::if_not_present(
        header::X_FRAME_OPTIONS,
        HeaderValue::from_static("DENY"),
    ))
    .layer(SetResponseHeaderLayer::if_not_present(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    ))
    .layer(
        tower_http::trace::TraceLayer::new_for_http().make_span_with(
            |req: &axum::http::Request<_>| {
                // The path only: the query may carry the token, which is never logged.
                tracing::info_span!("http", method = %req.method(), path = %req.uri().path())
            },
        ),
    )
    .with_state(state)
}
