//! The realtime worker: one thread owns the backend and the running job and ticks.
//!
//! One tick: wait for the deadline (the [`Pacer`], or a self-paced backend's `read`) → read
//! y → sensor checks → reference → controller → limiter (voltage, slew) → `commit` → write
//! u → push the sample → frozen / following-error / overrun checks → poll one command. The
//! tick never allocates, locks, logs or blocks (it runs inside `assert_no_alloc`); the job
//! came in boxed and goes back through the return ring to be dropped off-thread.
//!
//! States (DESIGN.md): idle (nothing armed, output at the safe value) → armed (the backend
//! said it is ready; the limiter starts at the safe value, so the output ramps from there)
//! → running → idle, and → fault from anywhere: the output ramps to the safe value at the
//! slew limit, the backend is disarmed, the fault latches until a `Reset` command.

use super::backend::{Backend, SafeOutput};
use super::job::{Command, Job, JobPace, Outcome, Sample, WorkerEvent};
use super::pacer::{now_ns, Pacer, Policy, Wake};
use super::safety::{Fault, Monitor};
use rtrb::{Consumer, Producer};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// State codes in [`WorkerShared::state`].
pub mod state {
    /// Idle.
    pub const IDLE: u8 = 0;
    /// Armed.
    pub const ARMED: u8 = 1;
    /// Running.
    pub const RUNNING: u8 = 2;
    /// Fault (latched).
    pub const FAULT: u8 = 3;
}

/// What the worker shares with other threads: atomics only (lock-free), plus the safe-output
/// handle of the armed backend (set while arming, outside the tick).
#[derive(Default)]
pub struct WorkerShared {
    /// [`state`] code.
    pub state: AtomicU8,
    /// Advances on every tick and every idle poll.
    pub heartbeat: AtomicU64,
    /// A job is armed or running: the watchdog watches.
    pub busy: AtomicBool,
    /// Set by the watchdog (the stall it saw, ms); the worker then fails the job.
    pub watchdog_ms: AtomicU32,
    /// Ticks since start.
    pub ticks: AtomicU64,
    /// Ticks of the running job done.
    pub job_done: AtomicU64,
    /// Ticks of the running job.
    pub job_ticks: AtomicU64,
    /// Missed deadlines since start.
    pub overruns: AtomicU64,
    /// Samples dropped on a full ring since start.
    pub dropped: AtomicU64,
    /// The worker thread is alive (cleared when it exits or panics).
    pub alive: AtomicBool,
    /// The armed backend's safe-output handle, for the watchdog.
    pub safe: Mutex<Option<Arc<dyn SafeOutput>>>,
}

/// The worker's ends of the rings.
pub struct WorkerIo {
    /// Commands in.
    pub commands: Consumer<Command>,
    /// Samples out.
    pub samples: Producer<Sample>,
    /// Events out.
    pub events: Producer<WorkerEvent>,
    /// Jobs handed back to be dropped off-thread.
    pub returns: Producer<Box<Job>>,
}

/// How the worker paces realtime jobs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacing {
    /// Sleep, sleep-then-spin or spin.
    pub policy: Policy,
    /// Spin before a deadline (sleep-spin).
    pub spin: Duration,
}

/// The worker.
pub struct Worker {
    io: WorkerIo,
    shared: Arc<WorkerShared>,
    backend: Box<dyn Backend>,
    pacing: Pacing,
    fault: Option<Fault>,
    tick: u64,
    next: Option<Box<Job>>,
    held_events: [Option<WorkerEvent>; 8],
}

/// How long the idle worker sleeps between command polls.
const IDLE_POLL: Duration = Duration::from_micros(200);
/// The longest ramp to the safe value (ticks at any rate: 1 s at 20 kHz).
const MAX_RAMP_TICKS: u64 = 20_000;

impl Worker {
    /// A worker on `backend`.
    pub fn new(
        backend: Box<dyn Backend>,
        io: WorkerIo,
        shared: Arc<WorkerShared>,
        pacing: Pacing,
    ) -> Self {
        Self {
            io,
            shared,
            backend,
            pacing,
            fault: None,
            tick: 0,
            next: None,
            held_events: [None; 8],
        }
    }

    /// Run until the command ring is abandoned (the executor dropped).
    pub fn run(mut self) {
        self.shared.alive.store(true, Ordering::Release);
        loop {
            self.flush();
            self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
            if let Some(job) = self.next.take() {
                self.run_job(job);
                continue;
            }
            match self.io.commands.pop() {
                Ok(cmd) => self.idle_command(cmd),
                Err(_) if self.io.commands.is_abandoned() => break,
                Err(_) => std::thread::sleep(IDLE_POLL),
            }
        }
        self.backend.disarm();
        self.shared.alive.store(false, Ordering::Release);
    }

    fn idle_command(&mut self, cmd: Command) {
        match cmd {
            Command::Load(job) => self.next = Some(job),
            Command::Cancel(_) => {}
            Command::EStop => self.latch(Fault::EStop),
            Command::Reset => {
                if self.fault.take().is_some() {
                    self.shared.state.store(state::IDLE, Ordering::Release);
                    self.event(WorkerEvent::Reset);
                }
            }
        }
    }

    fn latch(&mut self, f: Fault) {
        if self.fault.is_none() {
            self.fault = Some(f);
            self.event(WorkerEvent::Faulted(f));
        }
        self.shared.state.store(state::FAULT, Ordering::Release);
    }

    fn event(&mut self, e: WorkerEvent) {
        self.flush();
        if let Err(rtrb::PushError::Full(e)) = self.io.events.push(e) {
            if let Some(slot) = self.held_events.iter_mut().find(|s| s.is_none()) {
                *slot = Some(e);
            }
        }
    }

    /// Push the events a full ring held back. Never blocks.
    fn flush(&mut self) {
        for slot in self.held_events.iter_mut() {
            if let Some(e) = slot.take() {
                if let Err(rtrb::PushError::Full(e)) = self.io.events.push(e) {
                    *slot = Some(e);
                    break;
                }
            }
        }
    }

    /// Hand a finished job back to be dropped off-thread. Called between jobs (not in a
    /// tick): if the return ring is full it waits for the collector.
    fn hand_back(&mut self, mut job: Box<Job>) {
        self.flush();
        while let Err(rtrb::PushError::Full(back)) = self.io.returns.push(job) {
            if self.io.returns.is_abandoned() {
                return;
            }
            job = back;
            std::thread::sleep(IDLE_POLL);
        }
    }

    /// Arm, run and end one job; public so tests can drive a worker on their own thread.
    pub fn run_job(&mut self, mut job: Box<Job>) {
        let seq = job.seq;
        if let Some(f) = self.fault {
            self.end(job, Outcome::Failed(f), 0, Stats::default());
            return;
        }
        if let Some(b) = job.backend.take() {
            job.backend = Some(std::mem::replace(&mut self.backend, b));
        }
        self.shared.job_ticks.store(job.ticks, Ordering::Relaxed);
        self.shared.job_done.store(0, Ordering::Relaxed);
        self.shared.watchdog_ms.store(0, Ordering::Release);
        self.shared.state.store(state::ARMED, Ordering::Release);
        if let Err(e) = self.backend.arm(&job.arm) {
            self.backend.disarm();
            let f = Fault::Backend(e);
            self.latch(f);
            self.end(job, Outcome::Failed(f), 0, Stats::default());
            return;
        }
        *self.shared.safe.lock().expect("safe-output slot") = Some(self.backend.safe_output());
        // The watchdog watches realtime jobs; a fast job drives only the in-process
        // simulator, whose time stops with the worker.
        self.shared
            .busy
            .store(job.pace == JobPace::Realtime, Ordering::Release);
        self.event(WorkerEvent::Started { job: seq });
        self.shared.state.store(state::RUNNING, Ordering::Release);
        let (outcome, k, stats) = assert_no_alloc::assert_no_alloc(|| self.ticks(&mut job));
        self.shared.busy.store(false, Ordering::Release);
        self.backend.disarm();
        if let Outcome::Failed(f) = outcome {
            self.latch(f);
        } else {
            self.shared.state.store(state::IDLE, Ordering::Release);
        }
        self.end(job, outcome, k, stats);
    }

    fn end(&mut self, job: Box<Job>, outcome: Outcome, ticks: u64, s: Stats) {
        self.event(WorkerEvent::Ended {
            job: job.seq,
            outcome,
            ticks,
            missed: s.missed,
            dropped: s.dropped,
            lost: s.lost,
            late: s.late,
            wall_ns: s.wall_ns,
        });
        self.hand_back(job);
    }

    /// The tick loop and the ramp to the safe value. Runs under `assert_no_alloc`.
    fn ticks(&mut self, job: &mut Job) -> (Outcome, u64, Stats) {
        let realtime = job.pace == JobPace::Realtime;
        let paced = realtime && !self.backend.paces_itself();
        let mut pacer = Pacer::new(self.pacing.policy, job.arm.rate_hz, self.pacing.spin);
        let mut mon = Monitor::new(job.safety);
        let before = self.backend.counters();
        let mut stats = Stats::default();
        let t0 = now_ns();
        let mut k = 0;
        let mut outcome = Outcome::Done;
        while k < job.ticks {
            let wake = if paced {
                pacer.wait()
            } else {
                Wake {
                    lateness_ns: 0,
                    missed: 0,
                }
            };
            if let Err(o) = self.tick(job, &mut mon, k, wake, &mut stats) {
                outcome = o;
                break;
            }
            k += 1;
        }
        stats.wall_ns = now_ns() - t0;
        self.ramp_to_safe(job, &mut pacer, paced);
        let after = self.backend.counters();
        stats.lost = after.lost - before.lost;
        stats.late = after.late - before.late;
        stats.missed = pacer.missed;
        (outcome, k, stats)
    }

    #[inline]
    fn tick(
        &mut self,
        job: &mut Job,
        mon: &mut Monitor,
        k: u64,
        wake: Wake,
        stats: &mut Stats,
    ) -> Result<(), Outcome> {
        let fail = |f: Fault| Outcome::Failed(f);
        self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        if wake.missed > 0 {
            self.shared
                .overruns
                .fetch_add(wake.missed, Ordering::Relaxed);
        }
        let stalled = self.shared.watchdog_ms.load(Ordering::Acquire);
        if stalled != 0 {
            return Err(fail(Fault::Watchdog(stalled)));
        }
        let y = self.backend.read().map_err(|e| fail(Fault::Backend(e)))?;
        mon.check_sensor(y, job.closed_loop).map_err(fail)?;
        let r = job.reference.at(k);
        let u_cmd = job.controller.compute(r, y);
        let u = job.limiter.apply(u_cmd);
        job.controller.commit(u);
        self.backend.write(u).map_err(|e| fail(Fault::Backend(e)))?;
        let sample = Sample {
            job: job.seq,
            k,
            tick: self.tick,
            yr_um: if job.closed_loop { r } else { f64::NAN },
            y_um: y,
            u_v: u,
            lateness_ns: wake.lateness_ns,
        };
        self.tick += 1;
        self.shared.ticks.store(self.tick, Ordering::Relaxed);
        self.push_sample(job.pace, sample, stats);
        mon.check_tick(k, job.closed_loop.then_some(r), y, u, wake.missed)
            .map_err(fail)?;
        self.shared.job_done.store(k + 1, Ordering::Relaxed);
        if let Ok(cmd) = self.io.commands.pop() {
            match cmd {
                Command::Cancel(s) if s == job.seq => return Err(Outcome::Cancelled),
                Command::Cancel(_) => {}
                Command::EStop => return Err(fail(Fault::EStop)),
                Command::Reset => {}
                Command::Load(next) => self.next = Some(next),
            }
        }
        if let Some(f) = self.backend.fault() {
            return Err(fail(Fault::Backend(f)));
        }
        Ok(())
    }

    #[inline]
    fn push_sample(&mut self, pace: JobPace, mut s: Sample, stats: &mut Stats) {
        loop {
            match self.io.samples.push(s) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) => match pace {
                    // Fast pace: no deadline to miss, and a recording never loses samples.
                    JobPace::Fast if !self.io.samples.is_abandoned() => {
                        s = back;
                        self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
                        std::thread::yield_now();
                    }
                    _ => {
                        stats.dropped += 1;
                        self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                },
            }
        }
    }

    /// Slew-limited ramp of the output to the safe value, paced like the run. A backend
    /// that can no longer be read is left to its own safe timeout (disarm follows).
    fn ramp_to_safe(&mut self, job: &mut Job, pacer: &mut Pacer, paced: bool) {
        let safe = job.limiter.limits().safe_v;
        for _ in 0..MAX_RAMP_TICKS {
            if job.limiter.previous() == safe {
                return;
            }
            if paced {
                pacer.wait();
            }
            self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
            if self.backend.read().is_err() {
                return;
            }
            let u = job.limiter.toward_safe();
            if self.backend.write(u).is_err() {
                return;
            }
        }
    }
}

/// Counters of one job.
#[derive(Debug, Clone, Copy, Default)]
struct Stats {
    missed: u64,
    dropped: u64,
    lost: u64,
    late: u64,
    wall_ns: u64,
}

/// The other ends of a worker's rings.
pub struct WorkerEnds {
    /// Commands to the worker.
    pub commands: Producer<Command>,
    /// Samples from it.
    pub samples: Consumer<Sample>,
    /// Events from it.
    pub events: Consumer<WorkerEvent>,
    /// Jobs it hands back.
    pub returns: Consumer<Box<Job>>,
}

/// A worker with fresh rings of the standard capacities, and their other ends.
pub fn with_rings(
    backend: Box<dyn Backend>,
    pacing: Pacing,
) -> (Worker, WorkerEnds, Arc<WorkerShared>) {
    use super::job::{COMMAND_CAPACITY, EVENT_CAPACITY, RETURN_CAPACITY, SAMPLE_CAPACITY};
    let (commands, cmd_rx) = rtrb::RingBuffer::new(COMMAND_CAPACITY);
    let (s_tx, samples) = rtrb::RingBuffer::new(SAMPLE_CAPACITY);
    let (e_tx, events) = rtrb::RingBuffer::new(EVENT_CAPACITY);
    let (r_tx, returns) = rtrb::RingBuffer::new(RETURN_CAPACITY);
    let shared = Arc::new(WorkerShared::default());
    let io = WorkerIo {
        commands: cmd_rx,
        samples: s_tx,
        events: e_tx,
        returns: r_tx,
    };
    let w = Worker::new(backend, io, shared.clone(), pacing);
    (
        w,
        WorkerEnds {
            commands,
            samples,
            events,
            returns,
        },
        shared,
    )
}
