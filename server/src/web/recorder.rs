//! The task that persists what the executor reports: running, then the result with its
//! recording (written atomically first), or the failure.
//!
//! When the data directory cannot be written (RELIABILITY.md 21): a recording that cannot
//! be written fails the experiment with the reason, its metrics dropped (nothing that the
//! data would back is reported), the temporary file removed; a result that the database
//! cannot take is kept in memory, failed with the reason, and served from there. The
//! actuator is already at the safe value: recordings are written after the run has ramped
//! the output down.

use crate::exec::{Executor, ExperimentEvent};
use crate::store::{files, Store};
use serde_json::{json, Value};
use std::sync::Arc;
use tokio::sync::broadcast;

/// Start persisting the executor's events.
pub fn start(exec: &Arc<dyn Executor>, store: Arc<Store>) {
    let events = exec.events();
    tokio::spawn(run(events, store));
}

async fn run(mut events: broadcast::Receiver<ExperimentEvent>, store: Arc<Store>) {
    loop {
        match events.recv().await {
            Ok(ev) => {
                let store = store.clone();
                let done = tokio::task::spawn_blocking(move || persist(&store, ev)).await;
                if let Err(e) = done {
                    tracing::error!(error = %e, "persisting an experiment event panicked");
                }
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::error!(missed = n, "the recorder missed experiment events");
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}

fn persist(store: &Store, ev: ExperimentEvent) {
    let (id, outcome) = match ev {
        ExperimentEvent::Started { id } => {
            let r = store.transition(&id, &["queued"], "running", None);
            (id, r.map(|_| ()))
        }
        ExperimentEvent::Finished {
            id,
            result,
            recording,
        } => {
            let r = finish(store, &id, json!(*result), Some(&recording));
            (id, r)
        }
        ExperimentEvent::Ended {
            id,
            result,
            recording,
        } => {
            let r = finish(store, &id, json!(*result), recording.as_deref());
            (id, r)
        }
    };
    if let Err(e) = outcome {
        tracing::error!(%id, error = %e, "could not store the experiment");
    }
}

/// `doc` as failed with `reason`, without the metrics its data would back.
fn failed(doc: &mut Value, reason: String) {
    doc["state"] = json!("failed");
    doc["error"] = json!(reason);
    doc["metrics"] = json!({});
    if let Some(o) = doc.as_object_mut() {
        o.remove("frequency_response");
    }
}

fn finish(
    store: &Store,
    id: &str,
    mut doc: Value,
    rec: Option<&crate::experiment::Recording>,
) -> Result<(), crate::store::StoreError> {
    let mut name = None;
    if let Some(rec) = rec {
        let path = store.recording_path(id);
        match files::write_recording(&path, rec) {
            Ok(()) => name = path.file_name().and_then(|n| n.to_str()).map(String::from),
            Err(e) => {
                tracing::error!(%id, error = %e, "writing the recording failed");
                failed(&mut doc, format!("writing the recording failed: {e}"));
            }
        }
    }
    if let Err(e) = store.update(id, &doc, name.as_deref()) {
        // The database cannot take it: serve it failed from memory, and do not leave a
        // recording that no result points to.
        if name.is_some() {
            let _ = std::fs::remove_file(store.recording_path(id));
        }
        let reason = match doc["error"].as_str() {
            Some(first) => format!("{first}; storing the result failed: {e}"),
            None => format!("storing the result failed: {e}"),
        };
        failed(&mut doc, reason);
        store.keep_unstored(id, doc);
        return Err(e);
    }
    Ok(())
}
