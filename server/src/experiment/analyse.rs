//! From a recording to the metrics of API.md (and the frequency response for bode).

use super::{Program, Recording};
use crate::spec::{Kind, LoopKind};
use piezo_control::metrics::{self, BodePoint, MetricsError};
use serde_json::{json, Map, Value};

/// Metrics of a finished experiment, and the frequency response for bode.
pub struct Analysis {
    /// Metric name → value (null where it does not apply or could not be determined).
    pub metrics: Map<String, Value>,
    /// Bode only.
    pub frequency_response: Option<Vec<BodePoint>>,
}

/// Window of a creep record in which the step metrics are computed (API.md: first 0.2 s).
pub const CREEP_STEP_WINDOW_S: f64 = 0.2;

/// Compute the metrics that apply to the program's kind.
pub fn analyse(p: &Program, rec: &Recording) -> Result<Analysis, MetricsError> {
    let fs = rec.sample_rate_hz;
    let closed = p.spec.loop_kind == LoopKind::Closed;
    let mut m = Map::new();
    let mut fr = None;
    match p.spec.kind {
        Kind::Step | Kind::Creep => {
            let at = p.step_tick.unwrap_or(0) as usize;
            let end = if p.spec.kind == Kind::Creep {
                (at + (CREEP_STEP_WINDOW_S * fs) as usize).min(rec.len())
            } else {
                rec.len()
            };
            let target = closed.then_some(p.spec.offset + p.spec.amplitude);
            let s = metrics::step_metrics(&rec.y_um[..end], fs, at, target)?;
            merge(&mut m, serde_json::to_value(s).expect("plain numbers"));
            if p.spec.kind == Kind::Creep {
                m.insert(
                    "creep_pct".into(),
                    json!(metrics::creep_pct(&rec.y_um, fs, at)?),
                );
            }
        }
        Kind::Sine => {
            let x = if closed { &rec.yr_um } else { &rec.u_v };
            let yr = closed.then_some(&rec.yr_um[..]);
            let s = metrics::sine_metrics(
                &rec.y_um,
                x,
                yr,
                fs,
                p.spec.frequency_hz.expect("validated"),
            )?;
            merge(&mut m, serde_json::to_value(s).expect("plain numbers"));
        }
        Kind::Bode => {
            let x = if closed { &rec.yr_um } else { &rec.u_v };
            let points = p.sweep.as_deref().unwrap_or(&[]);
            let mut f = Vec::with_capacity(points.len());
            let mut h = Vec::with_capacity(points.len());
            for pt in points {
                let (a, b) = (pt.measure_tick as usize, pt.end_tick as usize);
                let py = metrics::phasor(&rec.y_um[a..b], fs, pt.frequency_hz)?;
                let px = metrics::phasor(&x[a..b], fs, pt.frequency_hz)?;
                f.push(pt.frequency_hz);
                h.push(py / px);
            }
            let resp = metrics::frequency_response(&f, &h)?;
            let b = metrics::bode_metrics(&resp)?;
            merge(&mut m, serde_json::to_value(b).expect("plain numbers"));
            fr = Some(resp);
        }
    }
    Ok(Analysis {
        metrics: m,
        frequency_response: fr,
    })
}

/// Copy an object's fields, turning non-finite numbers into null (never NaN in JSON).
fn merge(into: &mut Map<String, Value>, v: Value) {
    if let Value::Object(o) = v {
        for (k, v) in o {
            into.insert(k, v);
        }
    }
}
