//! The result document of API.md.

use super::analyse::Analysis;
use crate::spec::Spec;
use piezo_control::metrics::BodePoint;
use serde::Serialize;
use serde_json::{Map, Value};

/// Experiment state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Waiting in the queue.
    Queued,
    /// On the worker.
    Running,
    /// Finished with metrics.
    Done,
    /// Ended by an error (see `error`).
    Failed,
    /// Stopped by a user.
    Cancelled,
}

/// Timing of a realtime run (API.md `timing`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Timing {
    pub rate_hz: f64,
    pub overruns: u64,
    pub period_error_p99_us: f64,
    pub period_error_max_us: f64,
    pub dropped_samples: u64,
}

/// API.md "Result".
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentResult {
    pub id: String,
    pub spec: Spec,
    pub state: State,
    pub progress: f64,
    pub error: Option<String>,
    pub metrics: Map<String, Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frequency_response: Option<Vec<BodePoint>>,
    pub samples: u64,
    pub plant_time_s: f64,
    pub wall_time_s: f64,
    pub timing: Option<Timing>,
    pub models: Value,
    /// Start time, RFC 3339 UTC.
    pub started_at: String,
    /// The instrument's version.
    pub version: String,
    /// Units of the fields above.
    pub units: Value,
}

impl ExperimentResult {
    /// A result that ended without metrics: failed (with the reason) or cancelled.
    pub fn ended(id: String, spec: Spec, state: State, error: Option<String>) -> Self {
        let mut r = Self::done(
            id,
            spec,
            Analysis {
                metrics: Map::new(),
                frequency_response: None,
            },
            0,
            0.0,
        );
        r.state = state;
        r.error = error;
        r.progress = 0.0;
        r
    }

    /// A finished result.
    pub fn done(
        id: String,
        spec: Spec,
        analysis: Analysis,
        samples: u64,
        plant_time_s: f64,
    ) -> Self {
        Self {
            id,
            spec,
            state: State::Done,
            progress: 1.0,
            error: None,
            metrics: analysis.metrics,
            frequency_response: analysis.frequency_response,
            samples,
            plant_time_s,
            wall_time_s: 0.0,
            timing: None,
            models: Value::Null,
            started_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            version: env!("CARGO_PKG_VERSION").to_string(),
            units: serde_json::json!({
                "displacement": "µm", "voltage": "V", "time": "s", "frequency": "Hz",
                "gain": "dB", "phase": "deg", "percent": "%"
            }),
        }
    }
}
