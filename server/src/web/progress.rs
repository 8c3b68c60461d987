//! Progress and time left of the running experiment, as REST, health and telemetry report
//! them.
//!
//! The executor's [`Status`] alone is not enough, for two reasons:
//! - between the dispatch of experiment N+1 and the worker's start of it, the status names
//!   N+1 but its tick counters are still N's (progress 1.0 for an experiment that has not
//!   started);
//! - between the worker's last tick and the stored result (analysis, recording written to
//!   disk), the executor no longer names the experiment while its stored state is still
//!   `running` (progress 0 after 1.0).
//!
//! The [`Tracker`] follows the executor's events: an experiment's progress counts only once
//! its `Started` event was seen (which the worker sends after resetting its counters), never
//! goes back, and holds its last value until the result is stored. It remembers the last
//! [`KEPT`] experiments, since the recorder may still be writing one result when the next
//! experiment starts.

use crate::exec::{Executor, ExperimentEvent, Status};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use tokio::sync::broadcast;

/// The running (or finishing) experiment as the tracker follows it.
#[derive(Debug, Clone)]
struct Track {
    id: String,
    started: Instant,
    progress: f64,
    /// The worker is done with it (result being analysed or stored).
    ended: bool,
}

/// What the tracker says about one experiment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Live {
    /// 0..1, never decreasing.
    pub progress: f64,
    /// Wall time since it started (s).
    pub elapsed_s: f64,
    /// The worker is done with it; its result is on the way.
    pub ended: bool,
}

impl Live {
    /// Wall time still needed (s): in realtime pace the plant time still to run (a lower
    /// bound: missed deadlines only add to it); in fast pace extrapolated from the elapsed
    /// wall time (None before 1 % of the run); 0 once the worker is done with it.
    pub fn time_left_s(&self, plant_time_s: f64, realtime: bool) -> Option<f64> {
        if self.ended {
            Some(0.0)
        } else if realtime {
            Some((1.0 - self.progress) * plant_time_s)
        } else if self.progress >= 0.01 {
            Some(self.elapsed_s * (1.0 - self.progress) / self.progress)
        } else {
            None
        }
    }
}

/// Experiments remembered (the newest is the one running or finishing).
pub const KEPT: usize = 8;

/// Follows the executor's events (cheap to share).
#[derive(Default)]
pub struct Tracker {
    tracks: Mutex<VecDeque<Track>>,
}

/// The tracker's view at one instant: what it knows of its recent experiments.
#[derive(Debug, Clone, Default)]
pub struct Lives(Vec<(String, Live)>);

impl Lives {
    /// What is known of experiment `id`.
    pub fn get(&self, id: &str) -> Option<Live> {
        self.0.iter().find(|(i, _)| i == id).map(|(_, l)| *l)
    }
}

impl Tracker {
    /// A tracker fed by `exec`'s events, on the current runtime.
    pub fn start(exec: &Arc<dyn Executor>) -> Arc<Self> {
        let me = Arc::new(Self::default());
        let events = exec.events();
        tokio::spawn(follow(me.clone(), events));
        me
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<Track>> {
        self.tracks.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Take note of an executor event.
    pub fn event(&self, ev: &ExperimentEvent) {
        let mut t = self.lock();
        match ev {
            ExperimentEvent::Started { id } => {
                if t.len() == KEPT {
                    t.pop_front();
                }
                t.push_back(Track {
                    id: id.clone(),
                    started: Instant::now(),
                    progress: 0.0,
                    ended: false,
                });
            }
            ExperimentEvent::Finished { id, result, .. }
            | ExperimentEvent::Ended { id, result, .. } => {
                if let Some(tr) = t.iter_mut().find(|tr| tr.id == *id) {
                    tr.ended = true;
                    tr.progress = tr.progress.max(result.progress.clamp(0.0, 1.0));
                }
            }
        }
    }

    /// The executor's status with the running experiment's progress made trustworthy (0
    /// until its start was seen, never decreasing), and what the tracker knows of its
    /// recent experiments.
    pub fn status(&self, exec: &dyn Executor) -> (Status, Lives) {
        // Lock first, then read the executor: a `Started` seen here was sent after the
        // worker reset its counters, so the status read below counts the new run.
        let mut t = self.lock();
        let mut status = exec.status();
        let running = status.running.clone();
        let mut progress = 0.0;
        let lives = t
            .iter_mut()
            .map(|tr| {
                let on_worker = !tr.ended && running.as_deref() == Some(tr.id.as_str());
                if on_worker {
                    tr.progress = status.progress.clamp(tr.progress, 1.0);
                    progress = tr.progress;
                }
                // Ended only once its `Finished`/`Ended` event is in (with the run's final
                // progress): between the worker letting go and that event, progress and
                // time left stay as the last tick count had them, so that they never
                // disagree (time left 0 at progress 0.986 was seen in CI).
                let live = Live {
                    progress: tr.progress,
                    elapsed_s: tr.started.elapsed().as_secs_f64(),
                    ended: tr.ended,
                };
                (tr.id.clone(), live)
            })
            .collect();
        status.progress = progress;
        (status, Lives(lives))
    }
}

async fn follow(tracker: Arc<Tracker>, mut events: broadcast::Receiver<ExperimentEvent>) {
    loop {
        match events.recv().await {
            Ok(ev) => tracker.event(&ev),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(missed = n, "the progress tracker missed experiment events");
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_left_by_pace() {
        let l = Live {
            progress: 0.25,
            elapsed_s: 2.0,
            ended: false,
        };
        assert_eq!(l.time_left_s(8.0, true), Some(6.0));
        assert_eq!(l.time_left_s(8.0, false), Some(6.0));
        let early = Live {
            progress: 0.001,
            ..l
        };
        assert_eq!(early.time_left_s(8.0, false), None);
        let ended = Live { ended: true, ..l };
        assert_eq!(ended.time_left_s(8.0, true), Some(0.0));
    }
}
