//! The independent watchdog (RELIABILITY 7): a thread of its own that forces the safe output
//! when the worker stops ticking (stalled or hung) or panics.
//!
//! Rules, checked every [`WATCHDOG_POLL`]:
//! - the worker panicked (`WorkerShared::panics` advanced; the panic wakes this thread as
//!   it starts): trip at once;
//! - the worker's heartbeat has not advanced for longer than the bound the worker set for
//!   its job (`WorkerShared::stall_limit_ms`): [`WATCHDOG_TIMEOUT`] in a realtime job (plus
//!   a self-paced backend's own read timeout), [`WATCHDOG_TIMEOUT_NO_DEADLINE`] in a
//!   fast-pace job and between jobs (idle, arming, fault: the idle worker beats every
//!   200 µs): trip.
//!
//! A trip forces the safe value through the armed backend's
//! [`super::backend::SafeOutput`] (for UDP: a safe packet through a cloned socket; the
//! target's own host-silence timeout backs it up) and counts it
//! (`WorkerShared::watchdog_trips`); a stall trip also flags the stall
//! (`WorkerShared::watchdog_ms`), so the worker fails the job with a watchdog fault if it
//! ever resumes, or latches a watchdog fault if it was idle. After a panic the worker waits for the trip before it disarms the backend
//! itself and fails the job (`Worker::recover`).

use super::worker::WorkerShared;
use std::sync::atomic::Ordering;
use std::sync::{Arc, PoisonError};
use std::time::{Duration, Instant};

/// Longest a realtime job's worker may go without a tick (VM hiccups reach several ms).
pub const WATCHDOG_TIMEOUT: Duration = Duration::from_millis(50);
/// Longest the worker may go without a heartbeat when no deadline is at stake: a fast-pace
/// job (the simulated plant's time stops with the worker, so a stall harms nothing, but a
/// hang must not leave the instrument running forever) and between jobs (the output is
/// held safe by the disarmed hardware, but a hung worker must show as a fault, not as an
/// idle instrument that never starts anything). Far above what a descheduled but healthy
/// thread sees on a loaded machine.
pub const WATCHDOG_TIMEOUT_NO_DEADLINE: Duration = Duration::from_secs(1);
/// How often the watchdog looks.
pub const WATCHDOG_POLL: Duration = Duration::from_millis(5);

/// Start the watchdog thread; it ends when `shared` is the last reference left.
///
/// The panic count it compares against is taken here, before the thread exists, and the
/// thread's handle (for the panic hook's wake-up) is registered before this returns: a
/// worker that panics right after (a fast job panics within microseconds) is never missed,
/// however late the new thread first runs.
pub fn spawn(shared: Arc<WorkerShared>) -> std::io::Result<std::thread::JoinHandle<()>> {
    let panics = shared.panics.load(Ordering::Acquire);
    let mine = shared.clone();
    let handle = std::thread::Builder::new()
        .name("rt-watchdog".into())
        .spawn(move || watch(&mine, panics))?;
    let _ = shared.watchdog_thread.set(handle.thread().clone());
    Ok(handle)
}

fn watch(shared: &Arc<WorkerShared>, mut panics: u64) {
    let mut last = shared.heartbeat.load(Ordering::Relaxed);
    let mut since = Instant::now();
    let mut tripped = false;
    while Arc::strong_count(shared) > 1 {
        // Woken early by a panic (`WorkerShared::note_panic`).
        std::thread::park_timeout(WATCHDOG_POLL);
        let p = shared.panics.load(Ordering::Acquire);
        if p != panics {
            panics = p;
            force_safe(shared);
            tracing::error!("watchdog: the worker panicked, output forced safe");
            continue;
        }
        let beat = shared.heartbeat.load(Ordering::Relaxed);
        let limit = match shared.stall_limit_ms.load(Ordering::Acquire) {
            0 => WATCHDOG_TIMEOUT_NO_DEADLINE,
            ms => Duration::from_millis(ms.into()),
        };
        if beat != last {
            last = beat;
            since = Instant::now();
            tripped = false;
            continue;
        }
        let stalled = since.elapsed();
        if stalled >= limit && !tripped {
            tripped = true;
            force_safe(shared);
            let ms = stalled.as_millis().clamp(1, u32::MAX as u128) as u32;
            shared.watchdog_ms.store(ms, Ordering::Release);
            tracing::error!(
                stalled_ms = ms,
                "watchdog: worker stalled, output forced safe"
            );
        }
    }
}

fn force_safe(shared: &WorkerShared) {
    if let Some(safe) = shared
        .safe
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .as_ref()
    {
        safe.force_safe();
    }
    shared.watchdog_trips.fetch_add(1, Ordering::AcqRel);
}
