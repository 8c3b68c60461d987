//! The collector thread: dispatches queued programs to the worker (built into jobs here,
//! off the realtime thread), drains the sample ring into the running experiment's full-rate
//! [`Recording`], publishes [`SampleBlock`]s (every [`BLOCK_SAMPLES`]), measures the period
//! error (hdrhistogram), computes the result when the experiment ends, emits
//! [`ExperimentEvent`]s, and drops what the worker hands back.

use super::backend::{ArmConfig, SimBackend};
use super::executor::{instrument_state, RtConfig, RtExecutor};
use super::job::{Command, Job, JobPace, Outcome, Sample, WorkerEvent};
use super::safety::{Fault, SafetyConfig};
use crate::exec::{ExperimentEvent, SampleBlock, Status, BLOCK_SAMPLES};
use crate::experiment::analyse::analyse;
use crate::experiment::models::models;
use crate::experiment::result::Timing;
use crate::experiment::{ExperimentResult, Program, Recording, State};
use crate::instrument::Instrument;
use crate::spec::{LoopKind, Pace};
use hdrhistogram::Histogram;
use std::collections::{HashSet, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

/// The executor's state shared between its handle and the collector.
pub struct ExecShared {
    /// Programs waiting.
    pub queue: VecDeque<(String, Program)>,
    /// The experiment on the worker.
    pub running: Option<Running>,
    /// Latched fault reason.
    pub fault: Option<String>,
    /// Job numbers whose cancel was asked.
    pub cancelled: HashSet<u64>,
    /// What realtime privileges were asked and granted.
    pub realtime: Vec<String>,
    /// Stop the collector.
    pub shutdown: bool,
}

impl ExecShared {
    pub(super) fn new(realtime: Vec<String>) -> Self {
        Self {
            queue: VecDeque::new(),
            running: None,
            fault: None,
            cancelled: HashSet::new(),
            realtime,
            shutdown: false,
        }
    }
}

/// The experiment on the worker, as the handle sees it.
#[derive(Debug, Clone)]
pub struct Running {
    /// Its id.
    pub id: String,
    /// Its job number.
    pub seq: u64,
}

/// The running experiment as the collector records it.
struct Current {
    id: String,
    seq: u64,
    program: Program,
    rec: Recording,
    lateness: Histogram<u64>,
    realtime: bool,
    filled: u64,
    started: Instant,
}

/// The collector.
pub struct Collector {
    exec: Weak<RtExecutor>,
    cfg: RtConfig,
    samples: rtrb::Consumer<Sample>,
    events: rtrb::Consumer<WorkerEvent>,
    returns: rtrb::Consumer<Box<Job>>,
    current: Option<Current>,
    next_seq: u64,
    block: Block,
}

#[derive(Default)]
struct Block {
    seq: u64,
    first_tick: u64,
    yr: Vec<f64>,
    y: Vec<f64>,
    u: Vec<f64>,
}

impl Collector {
    pub(super) fn new(
        exec: &Arc<RtExecutor>,
        cfg: RtConfig,
        samples: rtrb::Consumer<Sample>,
        events: rtrb::Consumer<WorkerEvent>,
        returns: rtrb::Consumer<Box<Job>>,
    ) -> Self {
        Self {
            exec: Arc::downgrade(exec),
            cfg,
            samples,
            events,
            returns,
            current: None,
            next_seq: 1,
            block: Block::default(),
        }
    }

    /// Run until the executor is dropped or shut down.
    pub fn run(mut self) {
        loop {
            let Some(exec) = self.exec.upgrade() else {
                return;
            };
            if exec.shared.lock().expect("executor state").shutdown {
                return;
            }
            let mut busy = false;
            while self.returns.pop().is_ok() {
                busy = true; // dropped here, off the realtime thread
            }
            busy |= self.drain(&exec);
            while let Ok(e) = self.events.pop() {
                busy = true;
                self.drain(&exec);
                self.event(&exec, e);
            }
            if self.current.is_none() {
                busy |= self.dispatch(&exec);
            }
            if self.current.is_some() && !exec.worker.alive.load(Ordering::Acquire) {
                // The worker catches its panics; this is a thread that ended anyway (a
                // panic while recovering): force the output safe here too.
                if let Some(safe) = exec
                    .worker
                    .safe
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .as_ref()
                {
                    safe.force_safe();
                }
                let cur = self.current.take().expect("checked");
                self.finish(&exec, cur, Outcome::Failed(Fault::WorkerDied), None);
                exec.shared.lock().expect("executor state").fault =
                    Some(Fault::WorkerDied.to_string());
            }
            drop(exec);
            if !busy {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }

    fn drain(&mut self, exec: &RtExecutor) -> bool {
        let mut any = false;
        while let Ok(s) = self.samples.pop() {
            any = true;
            if let Some(cur) = &mut self.current {
                if cur.seq == s.job {
                    while cur.filled < s.k {
                        // A sample dropped on a full ring (realtime): hold the last values.
                        let (a, b, c) = last(&cur.rec);
                        cur.rec.push(a, b, c);
                        cur.filled += 1;
                    }
                    cur.rec.push(s.yr_um, s.y_um, s.u_v);
                    cur.filled += 1;
                    if cur.realtime {
                        let _ = cur.lateness.record(s.lateness_ns.max(1));
                    }
                }
            }
            self.block_push(exec, &s);
        }
        any
    }

    fn block_push(&mut self, exec: &RtExecutor, s: &Sample) {
        if exec.samples.receiver_count() == 0 {
            return;
        }
        let b = &mut self.block;
        if b.y.is_empty() {
            b.first_tick = s.tick;
        }
        b.yr.push(s.yr_um);
        b.y.push(s.y_um);
        b.u.push(s.u_v);
        if b.y.len() >= BLOCK_SAMPLES {
            let block = SampleBlock {
                seq: b.seq,
                first_tick: b.first_tick,
                rate_hz: exec.inst.sample_rate_hz,
                yr_um: std::mem::take(&mut b.yr),
                y_um: std::mem::take(&mut b.y),
                u_v: std::mem::take(&mut b.u),
                status: status(exec),
            };
            b.seq += 1;
            let _ = exec.samples.send(Arc::new(block));
        }
    }

    fn dispatch(&mut self, exec: &RtExecutor) -> bool {
        let mut s = exec.shared.lock().expect("executor state");
        if s.fault.is_some() {
            return false;
        }
        let Some((id, program)) = s.queue.pop_front() else {
            return false;
        };
        let seq = self.next_seq;
        self.next_seq += 1;
        s.running = Some(Running {
            id: id.clone(),
            seq,
        });
        drop(s);
        let job = build_job(seq, &program, &exec.inst, &self.cfg);
        let realtime = job.pace == JobPace::Realtime;
        self.current = Some(Current {
            id,
            seq,
            rec: Recording::with_capacity(program.sample_rate_hz, program.ticks as usize),
            program,
            lateness: Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds"),
            realtime,
            filled: 0,
            started: Instant::now(),
        });
        if !exec.command(Command::Load(Box::new(job))) {
            let cur = self.current.take().expect("just set");
            self.finish(
                exec,
                cur,
                Outcome::Failed(super::safety::Fault::Watchdog(0)),
                None,
            );
        }
        true
    }

    fn event(&mut self, exec: &RtExecutor, e: WorkerEvent) {
        match e {
            WorkerEvent::Started { job } => {
                if let Some(cur) = self.current.as_mut().filter(|c| c.seq == job) {
                    cur.started = Instant::now();
                    let _ = exec
                        .events
                        .send(ExperimentEvent::Started { id: cur.id.clone() });
                }
            }
            WorkerEvent::Ended { job, outcome, .. } => {
                if let Some(cur) = self.current.take_if(|c| c.seq == job) {
                    self.finish(exec, cur, outcome, Some(e));
                }
            }
            WorkerEvent::Faulted(f) => {
                exec.shared.lock().expect("executor state").fault = Some(reason(exec, f));
            }
            WorkerEvent::Reset => {}
        }
    }

    fn finish(
        &mut self,
        exec: &RtExecutor,
        cur: Current,
        outcome: Outcome,
        ended: Option<WorkerEvent>,
    ) {
        let wall_s = cur.started.elapsed().as_secs_f64();
        {
            let mut s = exec.shared.lock().expect("executor state");
            s.running = None;
            s.cancelled.remove(&cur.seq);
        }
        let timing = match ended {
            Some(WorkerEvent::Ended {
                missed,
                dropped,
                lost,
                late,
                ..
            }) if cur.realtime => Some(Timing {
                rate_hz: cur.program.sample_rate_hz,
                overruns: missed + lost + late,
                period_error_p99_us: cur.lateness.value_at_quantile(0.99) as f64 / 1e3,
                period_error_max_us: cur.lateness.max() as f64 / 1e3,
                dropped_samples: dropped,
            }),
            _ => None,
        };
        let rec = Arc::new(cur.rec);
        let event = match outcome {
            Outcome::Done => match analyse(&cur.program, &rec) {
                Ok(analysis) => {
                    let mut r = ExperimentResult::done(
                        cur.id.clone(),
                        cur.program.spec.clone(),
                        analysis,
                        rec.len() as u64,
                        cur.program.plant_time_s(),
                    );
                    r.wall_time_s = wall_s;
                    r.timing = timing;
                    r.models = models(&cur.program, &exec.inst);
                    ExperimentEvent::Finished {
                        id: cur.id,
                        result: Box::new(r),
                        recording: rec,
                    }
                }
                Err(e) => ended_event(
                    cur.id,
                    &cur.program,
                    State::Failed,
                    Some(format!("analysis failed: {e}")),
                    rec,
                    timing,
                    wall_s,
                ),
            },
            Outcome::Cancelled => ended_event(
                cur.id,
                &cur.program,
                State::Cancelled,
                None,
                rec,
                timing,
                wall_s,
            ),
            Outcome::Failed(f) => ended_event(
                cur.id,
                &cur.program,
                State::Failed,
                Some(reason(exec, f)),
                rec,
                timing,
                wall_s,
            ),
        };
        let _ = exec.events.send(event);
    }
}

/// The reason of a fault as results and status give it: a panic with its message.
fn reason(exec: &RtExecutor, f: Fault) -> String {
    match f {
        Fault::Panicked { .. } => {
            let message = exec
                .worker
                .panic_message
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .clone()
                .unwrap_or_default();
            format!("{f} (panic: {message})")
        }
        _ => f.to_string(),
    }
}

fn ended_event(
    id: String,
    p: &Program,
    state: State,
    error: Option<String>,
    rec: Arc<Recording>,
    timing: Option<Timing>,
    wall_s: f64,
) -> ExperimentEvent {
    let mut r = ExperimentResult::ended(id.clone(), p.spec.clone(), state, error);
    r.samples = rec.len() as u64;
    r.progress = rec.len() as f64 / p.ticks.max(1) as f64;
    r.wall_time_s = wall_s;
    r.timing = timing;
    ExperimentEvent::Ended {
        id,
        result: Box::new(r),
        recording: Some(rec),
    }
}

fn last(r: &Recording) -> (f64, f64, f64) {
    match r.len() {
        0 => (f64::NAN, f64::NAN, f64::NAN),
        n => (r.yr_um[n - 1], r.y_um[n - 1], r.u_v[n - 1]),
    }
}

/// Build the worker's job of a program (off the realtime thread): a fresh simulated plant
/// per experiment on a sim instrument; realtime pace on hardware or when the spec asks.
pub fn build_job(seq: u64, p: &Program, inst: &Instrument, cfg: &RtConfig) -> Job {
    let backend = match (&p.plant, inst.is_hardware()) {
        (Some(model), false) => Some(Box::new(
            SimBackend::new(model.clone()).with_injection(cfg.inject),
        ) as Box<dyn super::Backend>),
        _ => None,
    };
    let realtime = p.spec.pace == Pace::Realtime || inst.is_hardware();
    Job {
        seq,
        ticks: p.ticks,
        reference: p.reference.clone(),
        controller: p.controller.clone(),
        limiter: p.limiter,
        closed_loop: p.spec.loop_kind == LoopKind::Closed,
        pace: if realtime {
            JobPace::Realtime
        } else {
            JobPace::Fast
        },
        arm: ArmConfig {
            rate_hz: p.sample_rate_hz,
            safe_v: p.limiter.limits().safe_v,
            seed: p.spec.seed,
        },
        panic_at: cfg
            .inject
            .panic_at
            .and_then(|(job, k)| (job == seq).then_some(k)),
        safety: cfg.safety.unwrap_or_else(|| {
            SafetyConfig::for_instrument(inst.displacement_limit_um, p.sample_rate_hz)
        }),
        backend,
    }
}

/// The executor's status.
pub fn status(exec: &RtExecutor) -> Status {
    let s = exec.shared.lock().expect("executor state");
    let w = &exec.worker;
    let (done, total) = (
        w.job_done.load(Ordering::Relaxed),
        w.job_ticks.load(Ordering::Relaxed),
    );
    Status {
        state: instrument_state(w.state.load(Ordering::Acquire), s.fault.as_ref()),
        running: s.running.as_ref().map(|r| r.id.clone()),
        progress: if s.running.is_some() && total > 0 {
            done as f64 / total as f64
        } else {
            0.0
        },
        queued: s.queue.len(),
        rate_hz: exec.inst.sample_rate_hz,
        overruns: w.overruns.load(Ordering::Relaxed),
        dropped_samples: w.dropped.load(Ordering::Relaxed),
        realtime: s.realtime.clone(),
    }
}
