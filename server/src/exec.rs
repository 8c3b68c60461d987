//! The boundary between the instrument's front ends (CLI, REST, telemetry) and whatever runs
//! experiments: the [`Executor`] trait, the instrument state, and the sample blocks that
//! stream out of the loop.
//!
//! Implementations: [`ThreadExecutor`] (fast pace, simulated plant, one background thread;
//! the first implementation) and the realtime worker (`rt`), which runs the loop at 20 kHz
//! on its own thread against any backend.

use crate::experiment::{ExperimentResult, Program, Recording};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

/// The instrument's safety state (DESIGN.md): `idle → armed → running → idle`, and from
/// anywhere `→ fault`, which latches until a reset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase", tag = "state", content = "reason")]
pub enum InstrumentState {
    /// Output at the safe value, nothing running.
    Idle,
    /// Backend ready, output ramping from the safe value, about to run.
    Armed,
    /// An experiment is running.
    Running,
    /// Latched fault (the reason); output at the safe value until `reset`.
    Fault(String),
}

/// Counters and what is running, for `/api/health` and telemetry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// Safety state.
    pub state: InstrumentState,
    /// Id of the running experiment.
    pub running: Option<String>,
    /// Its progress, 0..1.
    pub progress: f64,
    /// Experiments waiting.
    pub queued: usize,
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Missed deadlines since start.
    pub overruns: u64,
    /// Samples dropped between the loop and the collector since start.
    pub dropped_samples: u64,
    /// What realtime privileges were asked for and granted (free text per item).
    pub realtime: Vec<String>,
}

/// A block of consecutive full-rate samples from the loop, published about every 50 ms.
/// The telemetry hub decimates blocks for its clients.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleBlock {
    /// Block sequence number: advances by one per block produced, also for blocks dropped.
    pub seq: u64,
    /// Tick of the first sample since the loop started.
    pub first_tick: u64,
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Reference (µm; NaN in open loop or when idle).
    pub yr_um: Vec<f64>,
    /// Measured displacement (µm).
    pub y_um: Vec<f64>,
    /// Applied voltage (V).
    pub u_v: Vec<f64>,
    /// Status at the end of the block.
    pub status: Status,
}

/// What happened to an experiment.
#[derive(Debug, Clone)]
pub enum ExperimentEvent {
    /// It started running.
    Started { id: String },
    /// It finished with a result (state done) and its recording.
    Finished {
        id: String,
        result: Box<ExperimentResult>,
        recording: Arc<Recording>,
    },
    /// It failed or was cancelled; the result says which and why (no metrics).
    Ended {
        id: String,
        result: Box<ExperimentResult>,
        recording: Option<Arc<Recording>>,
    },
}

/// Why a submission was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SubmitError {
    /// The queue is full (REST: 429).
    #[error("the experiment queue is full ({0} waiting)")]
    QueueFull(usize),
    /// The instrument is in fault: reset first.
    #[error("the instrument is in fault ({0}): reset it first")]
    Fault(String),
}

/// Runs experiments. All methods return at once; none waits for the loop.
pub trait Executor: Send + Sync + 'static {
    /// Queue a program under `id`.
    fn submit(&self, id: String, program: Program) -> Result<(), SubmitError>;
    /// Cancel a queued or running experiment (output ramps to the safe value). False if
    /// unknown or already finished.
    fn cancel(&self, id: &str) -> bool;
    /// Emergency stop: output to the safe value now, state `fault` until `reset`.
    fn estop(&self);
    /// Clear a latched fault.
    fn reset(&self) -> Result<(), String>;
    /// The current status.
    fn status(&self) -> Status;
    /// Sample blocks as they come out of the loop (a lagging receiver loses blocks).
    fn samples(&self) -> broadcast::Receiver<Arc<SampleBlock>>;
    /// Experiment events (start, finish, failure).
    fn events(&self) -> broadcast::Receiver<ExperimentEvent>;
}

/// Most experiments waiting in a queue.
pub const QUEUE_CAPACITY: usize = 16;
/// Samples per published block (50 ms at 20 kHz).
pub const BLOCK_SAMPLES: usize = 1000;

#[derive(Default)]
struct Shared {
    queue: VecDeque<(String, Program)>,
    running: Option<String>,
    progress: f64,
    cancel: Option<String>,
    fault: Option<String>,
}

/// The first executor: runs fast-pace programs on a simulated plant, one at a time, on a
/// background thread, and publishes their samples and events.
pub struct ThreadExecutor {
    shared: Arc<(Mutex<Shared>, std::sync::Condvar)>,
    samples: broadcast::Sender<Arc<SampleBlock>>,
    events: broadcast::Sender<ExperimentEvent>,
    inst: crate::instrument::Instrument,
}

impl ThreadExecutor {
    /// Start the background thread.
    pub fn start(inst: crate::instrument::Instrument) -> Arc<Self> {
        let (samples, _) = broadcast::channel(256);
        let (events, _) = broadcast::channel(256);
        let me = Arc::new(Self {
            shared: Arc::default(),
            samples,
            events,
            inst,
        });
        let worker = me.clone();
        std::thread::Builder::new()
            .name("executor".into())
            .spawn(move || worker.run())
            .expect("spawn the executor thread");
        me
    }

    fn run(&self) {
        let (lock, cv) = &*self.shared;
        loop {
            let (id, program) = {
                let mut s = lock.lock().expect("executor lock");
                while s.queue.is_empty() {
                    s = cv.wait(s).expect("executor lock");
                }
                let job = s.queue.pop_front().expect("non-empty");
                s.running = Some(job.0.clone());
                s.progress = 0.0;
                job
            };
            let _ = self
                .events
                .send(ExperimentEvent::Started { id: id.clone() });
            let spec = program.spec.clone();
            let event = match crate::experiment::execute::execute(program, &self.inst) {
                Ok((mut result, rec)) => {
                    result.id = id.clone();
                    let rec = Arc::new(rec);
                    self.publish(&rec);
                    ExperimentEvent::Finished {
                        id: id.clone(),
                        result: Box::new(result),
                        recording: rec,
                    }
                }
                Err(e) => {
                    tracing::warn!(%id, error = %e, "experiment failed");
                    let result = ExperimentResult::ended(
                        id.clone(),
                        spec,
                        crate::experiment::State::Failed,
                        Some(e.to_string()),
                    );
                    ExperimentEvent::Ended {
                        id: id.clone(),
                        result: Box::new(result),
                        recording: None,
                    }
                }
            };
            let mut s = lock.lock().expect("executor lock");
            s.running = None;
            s.progress = 1.0;
            drop(s);
            let _ = self.events.send(event);
        }
    }

    fn publish(&self, rec: &Recording) {
        for (seq, start) in (0..rec.len()).step_by(BLOCK_SAMPLES).enumerate() {
            let end = (start + BLOCK_SAMPLES).min(rec.len());
            let block = SampleBlock {
                seq: seq as u64,
                first_tick: start as u64,
                rate_hz: rec.sample_rate_hz,
                yr_um: rec.yr_um[start..end].to_vec(),
                y_um: rec.y_um[start..end].to_vec(),
                u_v: rec.u_v[start..end].to_vec(),
                status: self.status(),
            };
            let _ = self.samples.send(Arc::new(block));
        }
    }
}

impl Executor for ThreadExecutor {
    fn submit(&self, id: String, program: Program) -> Result<(), SubmitError> {
        let (lock, cv) = &*self.shared;
        let mut s = lock.lock().expect("executor lock");
        if let Some(f) = &s.fault {
            return Err(SubmitError::Fault(f.clone()));
        }
        if s.queue.len() >= QUEUE_CAPACITY {
            return Err(SubmitError::QueueFull(s.queue.len()));
        }
        s.queue.push_back((id, program));
        cv.notify_one();
        Ok(())
    }

    fn cancel(&self, id: &str) -> bool {
        let mut s = self.shared.0.lock().expect("executor lock");
        let before = s.queue.len();
        s.queue.retain(|(q, _)| q != id);
        if s.queue.len() != before {
            return true;
        }
        if s.running.as_deref() == Some(id) {
            s.cancel = Some(id.to_string());
            return true;
        }
        false
    }

    fn estop(&self) {
        let mut s = self.shared.0.lock().expect("executor lock");
        s.fault = Some("emergency stop".into());
        s.queue.clear();
    }

    fn reset(&self) -> Result<(), String> {
        self.shared.0.lock().expect("executor lock").fault = None;
        Ok(())
    }

    fn status(&self) -> Status {
        let s = self.shared.0.lock().expect("executor lock");
        let state = match (&s.fault, &s.running) {
            (Some(f), _) => InstrumentState::Fault(f.clone()),
            (None, Some(_)) => InstrumentState::Running,
            (None, None) => InstrumentState::Idle,
        };
        Status {
            state,
            running: s.running.clone(),
            progress: s.progress,
            queued: s.queue.len(),
            rate_hz: self.inst.sample_rate_hz,
            overruns: 0,
            dropped_samples: 0,
            realtime: vec!["fast pace: no realtime privileges requested".into()],
        }
    }

    fn samples(&self) -> broadcast::Receiver<Arc<SampleBlock>> {
        self.samples.subscribe()
    }

    fn events(&self) -> broadcast::Receiver<ExperimentEvent> {
        self.events.subscribe()
    }
}
